"""Scripts that regenerate results/ (see `python -m experiments --help`)."""
