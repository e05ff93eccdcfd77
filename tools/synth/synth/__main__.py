import os
import sys

os.environ.setdefault("OMP_NUM_THREADS", "1")  # single core: numpy BLAS threads off

from .cli import main  # noqa: E402

sys.exit(main())
