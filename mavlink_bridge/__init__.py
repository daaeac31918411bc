"""dcaswarm mavlink_bridge package (see README)."""
