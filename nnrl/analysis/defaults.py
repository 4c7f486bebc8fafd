"""The explanations' default settings, as plain numbers.

What the analysis functions default to and what the readers' command lines (``nnrl.explain``,
``nnrl.render``, ``nnrl.diagnose``) show in their help and check against. Kept apart from the
analysis modules, which need JAX, so that a bad command line is refused without loading it
(issue 29); those modules import these names from here.
"""

DEFAULT_BASELINE = 0.5  # observations in [0, 1]: centred, still, upright (nnrl.analysis.attribution)
# Input optimisation defaults (nnrl.analysis.explain). Sharp actors (large weights) overshoot at
# lr 0.1 into a saturated region where the softmax's gradient vanishes; lr 0.01 does not, and 2000
# steps leave soft actors time to converge. The loss curve in the figure shows whether they did.
INPUT_STEPS, INPUT_LR = 2000, 0.01
# The chosen-action probability from which a policy is called deterministic (nnrl.analysis.diagnostics).
CHOSEN_THRESHOLD = 0.95
