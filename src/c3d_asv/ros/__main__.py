"""``python -m c3d_asv.ros backseat|frontseat ...`` (see :mod:`c3d_asv.ros.cli`)."""

import sys

from c3d_asv.ros.cli import main

sys.exit(main())
