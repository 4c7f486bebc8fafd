"""A run folder, the layer under training and analysis: what both write and read there.

``run_folder`` (the layout, the format marker, the lock, atomic writes, the parameters),
``record`` (what config.json records of the plan, and the check that a resumed run still
matches it), ``metrics`` (``metrics/<method>.csv`` and the training scores over its episodes),
``trained_run`` (``TrainedRun``: the one reader of a finished run) and ``exit_codes`` (every
command line's exit codes). It imports the settings (``nnrl.settings``) but never training,
analysis, the videos or the studies, which all import it (tests/test_layers.py).
"""
