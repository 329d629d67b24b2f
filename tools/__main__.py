"""``python -m tools`` runs the ``youbot-hil`` CLI."""

from tools.cli import main

raise SystemExit(main())
