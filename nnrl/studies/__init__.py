"""Reproduction studies: a TOML spec of factors and levels, run as ordinary nnrl run folders.

``spec`` parses and checks a spec and expands its design into cells; ``stages`` its
``[[stages]]`` (ordered passes with seeds of their own) and ``[[hypotheses]]``; ``runner`` runs
every cell through ``python -m nnrl.train`` (skipping finished cells, resuming the one in
progress); ``hypotheses`` records the declared hypotheses and tests them; ``report`` writes
``study.md``, ``study.csv``, ``variances.csv`` and the figures, with the statistics of
``nnrl.analysis.estimators`` and ``nnrl.analysis.stats``; ``executors`` runs the cells as Ray
tasks (``ray_cells``) or Slurm jobs (``slurm_cells``) instead, each still a ``runner.CellTask``. The
command line is ``python -m nnrl.study``.
"""
