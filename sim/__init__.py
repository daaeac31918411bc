"""dcaswarm sim package (see README)."""
