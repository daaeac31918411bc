"""dcaswarm command line and the plan→validate→deliver pipeline."""
