"""What a run is asked to do: ``config`` (``TrainConfig``, every setting; the checked ``Plan``;
``UsageError``; a config.json's settings read back with their types) and ``presets`` (the named
recipes, every value with its reason).

Below training, analysis and the studies, which all read settings: it imports none of them, nor
the run folder (``nnrl.runs``), and loads no JAX, so a bad command line is refused before
anything heavy loads (issue 29; tests/test_layers.py, tests/test_light_imports.py).
"""
