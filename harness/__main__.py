"""python -m harness COMMAND ...: the project's commands (see README)."""
from .cli import main

raise SystemExit(main())
