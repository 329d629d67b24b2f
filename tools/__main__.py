"""``python -m youbot_hil.tools`` runs the ``youbot-hil`` CLI."""

from youbot_hil.tools.cli.main import main

raise SystemExit(main())
