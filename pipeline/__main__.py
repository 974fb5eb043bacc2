"""``python -m pipeline ...``: the same command as ``armpipe ...`` (for a checkout without the entry point)."""

from pipeline.cli import main

main()
