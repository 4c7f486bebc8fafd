"""Training machinery: the chunk loop and the files it writes while it trains.

``output`` (which folder a run may take: new, resumed, overwritten), ``runner`` (the host loop
over jitted chunks), ``outcome`` (a trained method's results), ``checkpoint``, ``scalar_log``
(TensorBoard), ``memory``, ``devices``, ``vector_isa`` and ``teacher`` (a distilled run's
teacher). It reads its settings from ``nnrl.settings`` and writes the run folder through
``nnrl.runs``; it imports neither the readers of a run (``nnrl.analysis``, ``nnrl.video``),
which ``nnrl.experiment`` runs after it, nor a command line (tests/test_layers.py).
"""
