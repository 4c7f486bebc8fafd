"""Training machinery: the settings and presets, the chunk loop, the run folder and its files.

``config`` (``TrainConfig``, the checked ``Plan``), ``presets`` (every preset value and its
reason), ``output`` (which folder a run may take: new, resumed, overwritten), ``runner`` (the
host loop over jitted chunks), ``outcome`` (a trained method's results), ``finish`` (table,
Figure 1, explanations, videos), ``run_folder``, ``checkpoint``, ``scalar_log`` (TensorBoard),
``memory``, ``devices`` and ``teacher`` (a distilled run's teacher). Nothing here imports a command line (``nnrl.train``).
"""
