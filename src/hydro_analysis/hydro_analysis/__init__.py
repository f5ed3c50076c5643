"""ROS-free analysis of hydro runs: metrics, reports and figures from bags, and the in-process runners
(hydro-sim, hydro-compare)."""
