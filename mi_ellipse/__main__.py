"""``python -m mi_ellipse``: the ``mi-ellipse`` command."""
import sys

from .bench.cli import main

sys.exit(main())
