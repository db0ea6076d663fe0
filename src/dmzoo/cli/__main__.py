"""``python -m dmzoo.cli``: the ``dmzoo`` command."""
from dmzoo.cli import main

raise SystemExit(main())
