"""``python -m dcaswarm``."""

from dcaswarm.cli import main

main()
