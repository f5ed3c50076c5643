"""ROS-free analysis of hydro runs: metrics, reports and figures from bags, and the in-process runners
(hydro-sim, hydro-compare)."""

import os

# The runs here are single-threaded (hydro-campaign runs one per worker process): OpenBLAS's worker
# threads, started when numpy loads, would only spin, about 20 ms of a core in a hydro-sim start-up
# of 0.2 s. Set before any submodule imports numpy; a value the user set is kept.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
