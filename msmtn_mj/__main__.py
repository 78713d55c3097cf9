"""``python -m msmtn_mj``: the same as the ``msmtn-mj`` command."""

from msmtn_mj.app.cli import main

raise SystemExit(main())
