"""``python -m mi_ellipse``: the ``mi-ellipse`` command."""
import sys

from .cli import main

sys.exit(main())
