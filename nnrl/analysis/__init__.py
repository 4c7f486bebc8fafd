"""Reading a finished run: ``explain`` (the paper's Figures 2 and 3 and the interpretability
numbers), ``plots``, ``attribution``, ``faithfulness``, ``diagnostics``, ``defaults`` (the readers'
default settings), ``report`` (Table 1 and Figure 1), ``estimators`` (rliable's estimators and bootstrap, in numpy) and ``stats`` (the
comparisons on them: paired differences, the paired sign-flip test, Holm, subset variances).

It reads a run through ``nnrl.runs`` (``trained_run``: the one reader of a run folder) and
never imports training (``nnrl.training``; tests/test_layers.py)."""
