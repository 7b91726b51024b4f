"""``python -m e2depth_ros.train`` (what ``torchrun --nproc_per_node N -m e2depth_ros.train ...`` runs)."""

import sys

from e2depth_ros.train.cli import main

if __name__ == "__main__":
    sys.exit(main())
