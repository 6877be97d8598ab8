"""`python -m eval run PACKS... --model NAME` (see eval/cli.py and docs/eval.md)."""
from eval.cli import main

raise SystemExit(main())
