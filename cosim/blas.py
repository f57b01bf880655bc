"""The `hcm` process's BLAS: one thread, unless the user's environment asks for more.

numpy's and scipy's wheels each bundle OpenBLAS, which starts a pool of worker threads as it loads and lets them
spin, waiting for work, for about a tenth of a second before they sleep (and again after every threaded call).
The `hcm` commands give BLAS nothing that a second thread would speed up (their hot loops are compiled kernels on
10 x 10 systems), while that spinning thread takes one of the machine's cores from what does run in parallel: the
error estimate's twin, the plot worker, a sweep's workers. On the project's 2-core machine,
`hcm run scenes/pneumatic_snap.toml` started 60 ms sooner and ended 70 ms sooner (start-up 0.21 s against 0.15 s,
4 alternating runs each) with one BLAS thread. (The pymunk chain's independent reference,
``plant_models/chain_reference.py``, which tests and benchmarks run, solves larger systems and does gain from a
second thread: its tests took 25 % longer with one, run alone. Those keep numpy's default.)

``single_threaded`` sets the variables each BLAS reads as it loads, where the environment does not set them
already: it must run before numpy is imported (cosim/cli.py, first thing of the `hcm` program). The plot worker
and every process the command starts inherit them. A script or a test that calls the bench keeps its own setting.
"""

import os

THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
"""OpenBLAS (numpy's and scipy's wheels) and MKL (conda's numpy) read these when they load."""


def single_threaded(environ=os.environ):
    """Set each of THREAD_VARIABLES that ``environ`` does not set to 1; the names set."""
    chosen = [name for name in THREAD_VARIABLES if name not in environ]
    for name in chosen:
        environ[name] = "1"
    return chosen
