"""Reproduce the paper in one command: every (task, algorithm, seed) run, figures, report.

    python -m refdop.reproduce                          # the full grid, local processes
    python -m refdop.reproduce --tasks nav --seeds 2    # a part of it
    python -m refdop.reproduce --scheduler tcp://host:8786   # on a Dask cluster

The grid is the paper's (Fig. 3-5): nav and fetch run the six algorithms, handover
DOP, vanilla-UCT and Q-CP, each over 10 seeds with the task's preset config. One
unit of work is one (task, algo, seed) run (refdop.experiment.unit.run_unit), run on
local processes (refdop.experiment.executors) or on a Dask cluster (cluster.py), and only
this client writes files:

    DIR/manifest.json        the grid's identity, written first (store.py)
    DIR/results.jsonl        every finished run's lines, appended and fsync'd
    DIR/checkpoints/         the trained network of each run that has one
    DIR/figures/             {task}_rewards.png and {task}_states.png (figures.py)
    DIR/REPRODUCTION.md      configs, tables, figures, the claims, wall time (writer.py)
    DIR/invocations.jsonl    per invocation: wall time, runs done, executor, machine
    DIR/units.jsonl          per finished run: wall and CPU time, worker

A killed sweep resumes where it stopped; docs/reproduce.md says how to use a cluster.
"""

import os

# One BLAS thread in this process and, through the inherited environment, in every
# worker process it spawns; set before NumPy loads. An explicit setting wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
