"""The paper's actor as plain data: its layers by name, importable without flax.

``nnrl.networks`` builds the flax modules; the analysis, the videos and the command line
(``--pkt-layer``'s choices) name the layers from here, so that a bad command line is refused
before flax and JAX load (issue 29).
"""

# Names of the actor's Dense layers, in order (its flax parameter keys); nnrl.analysis.explain reads them.
ACTOR_LAYERS = ("hidden_0", "hidden_1", "output")
# Its hidden (ReLU2) layers: what PKT matches (nnrl.agents.distillation) and nnrl.diagnose counts units of.
HIDDEN_LAYERS = ACTOR_LAYERS[:-1]
