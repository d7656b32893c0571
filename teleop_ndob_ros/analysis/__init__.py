"""Analysis of runs: bags from offline results, metrics and figures from bags, replay.

* :func:`.record.record_result` writes an offline result as the graph's bag;
* :func:`.align.aligned_run` puts a bag's signals on the master's timeline (the slave
  interpolated in time), :mod:`.segments` finds the gain sets in force;
* :func:`.metrics.bag_metrics` computes the shared metrics object from a bag alone;
* :func:`.plots.plot_figures` draws the paper's Figures 4-7;
* :class:`.replay.ReplayNode` / :class:`.replay.LockstepReplayNode` republish a bag.

Importing this package loads neither rclpy nor matplotlib.
"""
