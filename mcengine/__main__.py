"""``python -m mcengine``: the ``mcengine`` command (runs this interpreter's copy of the package)."""
import sys

from .cli import main

sys.exit(main())
