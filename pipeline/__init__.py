"""armpipe: offline robot-arm recordings -> gated LED/FK datasets -> FK/IK models."""

import os as _os

# numpy's OpenBLAS starts a thread per core and, after each BLAS call, keeps them spinning for more work.
# armpipe's matrices are tiny (3x3 solves, per-window fits), so a parallel BLAS never pays and the spinning
# cost ingest about 0.3 ms of CPU per frame (8 % of a run, on 2 cores; measured with per-thread CPU of
# /proc/self/task). One BLAS thread, unless the user asked for more; it only takes effect when set before
# numpy is first imported, which importing ``pipeline`` does not do.
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__version__ = "0.1.0"
__all__ = ["__version__"]
