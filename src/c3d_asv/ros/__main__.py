"""``python -m c3d_asv.ros backseat|frontseat ...`` (see :mod:`c3d_asv.ros.cli`)."""

import sys

from c3d_asv.ros.cli import main

if __name__ == "__main__":
    sys.exit(main())
