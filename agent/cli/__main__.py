"""``python -m agent.cli``: the ``stepagent`` command."""

from agent.cli import main

raise SystemExit(main())
