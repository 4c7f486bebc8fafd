"""Reading a finished run: ``trained_run`` (the one reader of a run folder), ``explain`` (the
paper's Figures 2 and 3 and the interpretability numbers), ``plots``, ``report`` (Table 1 and
Figure 1), ``estimators`` (rliable's estimators and bootstrap, in numpy) and ``stats`` (the
comparisons on them: paired differences, the paired sign-flip test, Holm, subset variances)."""
