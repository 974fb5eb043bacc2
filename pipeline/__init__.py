"""armpipe: offline robot-arm recordings -> gated LED/FK datasets -> FK/IK models."""

import os as _os

# numpy's OpenBLAS and OpenCV each start a thread pool with a thread per core and, after each parallel call,
# keep its threads spinning for more work. armpipe parallelises over frames itself (decode pool, detection
# thread, chunk loaders) and its matrices and images are small (3x3 solves, per-window fits, 640x480
# frames), so an inner pool never pays: the spinning cost ingest about 0.3 ms (BLAS) and 0.1 ms (OpenCV) of
# CPU per frame, 8 % and 5 % of a run on 2 cores (per-thread CPU of /proc/self/task; ingest of the 120 s
# bench recording with and without). One thread each, unless the user set these; they take effect only when
# set before numpy / cv2 are first imported, which importing ``pipeline`` does not do.
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
_os.environ.setdefault("OPENCV_FOR_THREADS_NUM", "1")

__version__ = "0.1.0"
__all__ = ["__version__"]
