"""Figures and tables of the explainability analysis (`nnrl.explain`).

Figures are drawn on a bare `matplotlib.figure.Figure` rendered by Agg: no pyplot, so no
display and no global backend state is touched.

References:
  Kirtas et al., "Using Part-based Representations for Explainable Deep Reinforcement
  Learning", ECML PKDD 2023 (arXiv:2408.11455), Figures 2 and 3.
"""

from __future__ import annotations

import textwrap
from collections.abc import Sequence

import numpy as np
from matplotlib.figure import Figure

from nnrl.networks import ACTOR_LAYERS, RELU_CAP
from nnrl.runs.run_folder import save_figure

_SEQUENTIAL, _DIVERGING = "viridis", "RdBu_r"
_START_COLOUR, _RESULT_COLOURS = "0.7", ("tab:blue", "tab:orange")


def _wrap(names: Sequence[str], width: int = 10) -> list[str]:
  return [textwrap.fill(name, width) for name in names]


def _heatmap(ax, values: np.ndarray, vmin: float, vmax: float, cmap: str, annotate: bool,
             fontsize: float = 8):
  """Draws a 2-D array with an optional value in every cell; returns the image."""
  image = ax.imshow(values, cmap=cmap, vmin=vmin, vmax=vmax, aspect="auto")
  if annotate:
    middle = (vmin + vmax) / 2
    top = float(np.max(np.abs(values)))
    # Enough digits for small actors (weights near the Exp(100) init are about 0.01).
    number_format = ".2f" if top >= 0.1 else ".3f" if top >= 0.01 else ".1e"
    for (row, col), value in np.ndenumerate(values):
      # Dark text on the light end of the colormap, light text on the dark end.
      light = value > middle if cmap == _SEQUENTIAL else abs(value - middle) > (vmax - vmin) / 4
      colour = "black" if light == (cmap == _SEQUENTIAL) else "white"
      # An exact 0 (a dead synapse, a silent unit) is written "0", apart from small values.
      text = "0" if value == 0 else format(value, number_format)
      ax.text(col, row, text, ha="center", va="center", fontsize=fontsize, color=colour)
  return image


def _weight_scale(kernel: np.ndarray) -> tuple[float, float, str]:
  """(vmin, vmax, cmap): 0..max for a non-negative kernel, symmetric about 0 otherwise."""
  top = float(np.max(np.abs(kernel))) or 1.0
  return (0.0, top, _SEQUENTIAL) if kernel.min() >= 0 else (-top, top, _DIVERGING)


def _shared_scale(responses: dict, hidden: int) -> tuple[float, float]:
  """Colour range of a hidden layer's response: 0 to its largest value in either state.

  A fixed 0..2 (the ReLU2 cap) would paint a small actor's responses uniformly dark.
  """
  top = float(np.max(responses[ACTOR_LAYERS[hidden]]))
  return 0.0, top if top > 0 else RELU_CAP


def plot_part_based(actor_params: dict, responses: dict, state_labels: Sequence[str], path: str,
                    observation_names: Sequence[str], action_names: Sequence[str],
                    title: str = "", outputs: str = "logits") -> None:
  """The paper's Figure 2: two states' layer responses around the actor's weights.

  Rows: state 0 (observation, each layer's response, action probabilities); the three
  kernels, each under the response it produces (biases omitted, as in the paper); state 1.
  Every cell is annotated with its value. Colours: observation and probabilities 0..1,
  each hidden layer 0..its largest response in either state (shared by the two states so
  that they compare), logits and signed kernels symmetric about 0, non-negative kernels 0..max.

  Args:
    actor_params: one actor's params (numpy leaves, no seed axis).
    responses: `nnrl.analysis.decomposition.layer_responses` of the two states (every leaf [2, width]).
    state_labels: the names of the two states.
    path: PNG file to write.
    observation_names, action_names: axis labels.
    title: figure title.
    outputs: what the last layer computes, a kind of ``nnrl.runs.trained_run.OUTPUT_KINDS``:
      "logits" (an actor), "q_values" (a DQN) or "advantages" (a dueling DQN's stream).
  """
  from nnrl.runs.trained_run import OUTPUT_KINDS
  shown = OUTPUT_KINDS[outputs]
  columns = [  # (response key, panel title, tick labels, colour scale or None = shared range)
      ("observation", "observation (normalised)", _wrap(observation_names), (0.0, 1.0)),
      (ACTOR_LAYERS[0], f"{ACTOR_LAYERS[0]} response (ReLU2)", None, _shared_scale(responses, 0)),
      (ACTOR_LAYERS[1], f"{ACTOR_LAYERS[1]} response (ReLU2)", None, _shared_scale(responses, 1)),
      (ACTOR_LAYERS[2], f"output ({shown})", list(action_names), None),
      ("probabilities", "action probabilities" if outputs == "logits" else f"softmax of the {shown}",
       list(action_names), (0.0, 1.0)),
  ]
  widths = [responses[key].shape[-1] for key, *_ in columns]
  # Two-unit panels get room for their titles; wider panels keep one cell per unit.
  grid_widths = [max(width, 3) for width in widths]
  grid_widths[0] = 1.4 * widths[0]  # room for the observation names
  # Fixed margins instead of a constrained layout: as readable, and twice as fast to draw.
  fig = Figure(figsize=(17, 9))
  grid = fig.add_gridspec(3, len(columns), width_ratios=grid_widths, height_ratios=[1, 4.5, 1],
                          left=0.07, right=0.99, top=0.92, bottom=0.07, wspace=0.3, hspace=0.3)
  logits = responses[ACTOR_LAYERS[2]]
  logit_scale = float(np.max(np.abs(logits))) or 1.0
  for row, state in zip((0, 2), range(2)):
    for col, (key, name, ticks, scale) in enumerate(columns):
      ax = fig.add_subplot(grid[row, col])
      vmin, vmax = scale if scale else (-logit_scale, logit_scale)
      cmap = _SEQUENTIAL if scale else _DIVERGING
      _heatmap(ax, responses[key][state][None, :], vmin, vmax, cmap, annotate=True,
               fontsize=8 if widths[col] > 4 else 9)
      ax.set_yticks([])
      ax.set_xticks(range(widths[col]), ticks if ticks else range(widths[col]), fontsize=8)
      ax.set_title(name, fontsize=9)
      if col == 0:
        ax.set_ylabel(textwrap.fill(state_labels[state], 14), fontsize=9, rotation=0,
                      ha="right", va="center")

  legend = fig.add_subplot(grid[1, 0])
  legend.axis("off")
  legend.text(0.0, 0.5, "weights (right):\nrows = inputs,\ncolumns = the units\nof the response\nabove them\n\n"
              "biases omitted", fontsize=9, va="center", transform=legend.transAxes)
  input_ticks = [_wrap(observation_names), None, None]
  for col, (layer, ticks) in enumerate(zip(ACTOR_LAYERS, input_ticks), start=1):
    kernel = np.asarray(actor_params[layer]["kernel"])
    vmin, vmax, cmap = _weight_scale(kernel)
    ax = fig.add_subplot(grid[1, col if col < 3 else slice(3, 5)])
    image = _heatmap(ax, kernel, vmin, vmax, cmap, annotate=kernel.size <= 40, fontsize=8)
    ax.set_title(f"weights {col}: {layer} kernel {kernel.shape[0]}x{kernel.shape[1]}", fontsize=9)
    ax.set_yticks(range(kernel.shape[0]), ticks if ticks else range(kernel.shape[0]), fontsize=8)
    if not ticks:
      ax.set_ylabel(f"{ACTOR_LAYERS[col - 2]} unit", fontsize=8, labelpad=1)
    ax.set_xticks(range(kernel.shape[1]),
                  list(action_names) if layer == ACTOR_LAYERS[-1] else range(kernel.shape[1]),
                  fontsize=8)
    fig.colorbar(image, ax=ax, location="bottom", shrink=0.8, aspect=30, pad=0.08)
  fig.suptitle(f"Part-based representation of the actor ({title})" if title else
               "Part-based representation of the actor", fontsize=12)
  save_figure(fig, path, dpi=110)


def plot_input_optimisation(optimised: dict, path: str, observation_names: Sequence[str],
                            action_names: Sequence[str], title: str = "",
                            paper_epochs: int = 5) -> None:
  """The paper's Figure 3: inputs optimised toward each action, and the loss curves.

  Args:
    optimised: one actor's `nnrl.analysis.input_optimisation.input_optimisation` (numpy, no seed axis):
      "starts" [R, 4], "results" [R, A, 4], "losses" [R, A, steps + 1],
      "start_probabilities" [R, A], "result_probabilities" [R, A].
    path: PNG file to write.
    observation_names, action_names: labels.
    title: figure title.
    paper_epochs: the paper's number of optimisation epochs, marked on the loss plot.
  """
  starts, results, losses = optimised["starts"], optimised["results"], optimised["losses"]
  num_starts, num_actions = results.shape[:2]
  fig = Figure(figsize=(11, 3.0 * num_starts + 3), layout="constrained")
  grid = fig.add_gridspec(num_starts + 1, num_actions, height_ratios=[1] * num_starts + [1.1])
  positions = np.arange(len(observation_names))
  for r in range(num_starts):
    label = "0.5 everywhere" if r == 0 else "N(0.5, 0.2) draw"
    for a, action in enumerate(action_names):
      ax = fig.add_subplot(grid[r, a])
      ax.bar(positions - 0.2, starts[r], 0.4, color=_START_COLOUR, label="start")
      ax.bar(positions + 0.2, results[r, a], 0.4, color=_RESULT_COLOURS[a % 2], label="optimised")
      ax.axhline(0.5, color="0.4", lw=0.8, ls=":")
      ax.set_ylim(0, 1.05)
      ax.set_xticks(positions, _wrap(observation_names, 12), fontsize=8)
      p_start, p_result = optimised["start_probabilities"][r, a], optimised["result_probabilities"][r, a]
      ax.set_title(f"({chr(97 + r)}.{a + 1}) start {label} -> {action}: "
                   f"p({action}) {p_start:.2f} -> {p_result:.2f}", fontsize=9)
      if r == 0 and a == 0:
        ax.legend(fontsize=7, loc="upper left")
  ax = fig.add_subplot(grid[num_starts, :])
  steps = np.arange(losses.shape[-1])
  for r in range(num_starts):
    for a, action in enumerate(action_names):
      ax.plot(steps + 1, np.maximum(losses[r, a], 1e-12), color=_RESULT_COLOURS[a % 2],
              ls=("-", "--", ":")[r % 3], label=f"({chr(97 + r)}.{a + 1}) {action}")
  ax.axvline(paper_epochs + 1, color="0.3", lw=0.8)
  ax.text(paper_epochs + 1, 0.98, f" after {paper_epochs} steps (paper: {paper_epochs} epochs)",
          transform=ax.get_xaxis_transform(), fontsize=8, va="top")
  ax.set_xscale("log")
  ax.set_yscale("log")
  ax.set_xlabel("step + 1")
  ax.set_ylabel("MSE to one-hot action")
  ax.legend(fontsize=7, ncol=num_starts, loc="lower left")
  fig.suptitle(f"Input optimisation with the actor frozen ({title})" if title else
               "Input optimisation with the actor frozen", fontsize=12)
  save_figure(fig, path, dpi=110)


def plot_deletion_curves(results: dict, path: str) -> None:
  """Per method, every explanation's normalised deletion and insertion curves (seed means).

  Args:
    results: explain.json's content; each method's ``mean["faithfulness"]["explanations"]``.
    path: PNG file to write (nothing is written when no method has curves).
  """
  from nnrl.analysis.faithfulness import EXPLANATIONS
  methods = {m: n["mean"].get("faithfulness", {}).get("explanations") for m, n in results["methods"].items()}
  methods = {m: c for m, c in methods.items() if c}
  if not methods:
    return
  fig = Figure(figsize=(3.6 * len(methods), 6.0), layout="constrained")
  axes = fig.subplots(2, len(methods), squeeze=False, sharey="row")
  styles = {"paper_parts": ("tab:green", "-"), "baseline_parts": ("tab:olive", "-"),
            "ig_zero": ("tab:purple", ":"), "ig_baseline": ("tab:purple", "--"),
            "shapley_margin": ("tab:red", "-"), "shapley_probability": ("tab:pink", "--"), "random": ("0.5", ":")}
  for column, (method, explanations) in enumerate(methods.items()):
    for row, kind in enumerate(("deletion", "insertion")):
      ax = axes[row, column]
      for name, numbers in explanations.items():
        curve = numbers[f"{kind}_curve_normalised"]
        colour, line = styles.get(name, ("k", "-"))
        ax.plot(np.arange(len(curve)), curve, color=colour, ls=line, marker="o", ms=3, label=EXPLANATIONS.get(name, name))
      ax.set_title(f"{method}: {kind}", fontsize=10)
      ax.set_xlabel(f"inputs {'replaced by the baseline' if kind == 'deletion' else 'put back from the state'}")
      ax.set_xticks(np.arange(len(curve)))
  axes[0, 0].set_ylabel("mean drop of the chosen action's probability\n/ mean |f(x) - f(baseline)|")
  axes[1, 0].set_ylabel("mean rise from the baseline\n/ mean |f(x) - f(baseline)|")
  axes[0, 0].legend(fontsize=6)
  fig.suptitle("Deletion and insertion, most evidence first (a faster rise is a more faithful order; "
               "a Q-network: its margin)", fontsize=10)
  save_figure(fig, path, dpi=110)


def _table(header: Sequence[str], rows: list[Sequence]) -> list[str]:
  lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
  return lines + ["| " + " | ".join(str(cell) for cell in row) + " |" for row in rows]


def _interval(d: Sequence[float]) -> str:
  return "-" if not np.isfinite(d[0]) else f"{d[0]:+.3f}" + (f" [{d[1]:+.3f}, {d[2]:+.3f}]" if np.isfinite(d[1]) else "")


def _faithfulness_lines(results: dict) -> list[str]:
  """explain.md's section on the explanations' faithfulness and compactness (nnrl.analysis.faithfulness)."""
  from nnrl.analysis.faithfulness import COMPARED, EXPLANATIONS, REFERENCE_BY_EXPLANATION
  methods = results["methods"]
  faithful = {m: n["mean"].get("faithfulness") for m, n in methods.items() if n["mean"].get("faithfulness")}
  if not faithful:
    return []
  number = lambda x, digits=3: "-" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"
  lines = ["", "## Faithfulness and compactness of the explanations", "",
           f"Mean over seeds, on each actor's own states, the same for every explanation; baseline "
           f"{results['settings'].get('faithfulness_baseline')}; observations read as "
           f"{results['settings'].get('inputs_read_as', 'x in [0, 1]')}.", ""]
  lines += _table(["method", "state share", "parts for 90% (paper)", "mean |f(x) - f(b)|", "near-zero share",
                   "b in x's piece",
                   "piece-change share", "IG error (max)", "IG from 0 error (max)", "Shapley error (max)"],
                  [[m, number(x["state_share"]), number(x["parts_for_90pct"], 2), number(x["mean_abs_change"]),
                    number(x["near_zero_share"]),
                    number(x["same_piece_share"]), number(x["piece_change_share"]),
                    f"{x['ig_completeness_error_max']:.1e}", f"{x['ig_zero_completeness_error_max']:.1e}",
                    f"{x['shapley_efficiency_error_max']:.1e}"] for m, x in faithful.items()])
  lines += ["", "Every explanation (normalised AOPC: the mean drop or rise at k = 1..3 of 4 inputs divided "
            "by the mean |f(x) - f(b)|; higher is more faithful):", ""]
  lines += _table(["method", "explanation", "deletion (normalised)", "insertion (normalised)", "AOPC (unnormalised)",
                   "parts for 90%", "rank agreement with Shapley"],
                  [[m, EXPLANATIONS[e], number(y["aopc_deletion_normalised"]), number(y["aopc_insertion_normalised"]),
                    number(y["aopc"], 4), number(y.get("parts_for_90pct"), 2), number(y.get("rank_agreement_with_shapley"))]
                   for m, x in faithful.items() for e, y in x["explanations"].items()])
  lines += ["", "Reference x explanation (normalised deletion / insertion AOPC):", ""]
  columns = list(next(iter(REFERENCE_BY_EXPLANATION.values())))
  lines += _table(["method", "reference"] + columns,
                  [[m, reference] + [f"{number(x['explanations'][key]['aopc_deletion_normalised'])} / "
                                     f"{number(x['explanations'][key]['aopc_insertion_normalised'])}"
                                     for key in keys.values()]
                   for m, x in faithful.items() for reference, keys in REFERENCE_BY_EXPLANATION.items()])
  lines += ["", "Each explanation minus the paper's parts, paired over seeds, 95% bootstrap intervals "
            "(normalised deletion; insertion):", ""]
  lines += _table(["method", "explanation", "deletion", "insertion"],
                  [[m, EXPLANATIONS[e], _interval(d["aopc_deletion_normalised"]), _interval(d["aopc_insertion_normalised"])]
                   for m, n in methods.items() for e, d in n.get("explanation_differences", {}).items()])
  first = next(iter(methods))
  for key, which in (("faithfulness_comparisons", "every seed"),
                     ("faithfulness_comparisons_balanced_seeds", "only the seeds that balance in both: greedy "
                      f"return >= {results.get('balanced_return', float('nan')):.1f}, 90% of the best seed's")):
    comparisons = results.get(key) or {}
    if not comparisons:
      continue
    lines += ["", f"{first} minus each method, the same explanation, paired over seeds ({which}), "
              "95% bootstrap intervals:", ""]
    rows = [[m, x["seeds"], "state share", _interval(x["state_share"]), "", "", ""] for m, x in comparisons.items()]
    rows += [[m, x["seeds"], EXPLANATIONS[e]] + [_interval(d[k]) if k in d else "-" for k in COMPARED]
             for m, x in comparisons.items() for e, d in x["explanations"].items()]
    lines += _table([f"{first} vs", "seeds", "explanation", "deletion (normalised)", "insertion (normalised)",
                     "parts for 90%", "rank agreement with Shapley"], rows)
  return lines


def _optimisation_lines(methods: dict, action_names: Sequence[str]) -> list[str]:
  """explain.md's Figure 3 over seeds: the most moved input against Shapley's first."""
  counts = lambda c: ", ".join(f"{name} {n}" for name, n in sorted(c.items(), key=lambda kv: -kv[1]))
  rows = [[m, a, counts(x["most_moved_counts"]), counts(x["shapley_top_counts"]),
           f"{x['agreement_with_shapley_share']:.3f}", f"{x['rank_agreement_with_shapley']:.3f}"]
          for m, n in methods.items() for a in action_names
          for x in [n["mean"]["input_optimisation"][a]] if "shapley_top_counts" in x]
  if not rows:
    return []
  return ["", "## Figure 3 over seeds: the most moved input and the Shapley ranking", "",
          "Seeds per input (the most moved per seed; the largest mean |Shapley value of the margin| on the "
          "actor's states), the share of seeds where the two agree, and their mean rank agreement over the inputs:", ""
          ] + _table(["method", "target", "most moved", "Shapley's first", "agreement", "rank agreement"], rows)


def markdown_report(results: dict, action_names: Sequence[str]) -> str:
  """explain.md: the numbers of explain.json side by side (seed mean, then per seed)."""
  settings, methods = results["settings"], results["methods"]
  layers = list(ACTOR_LAYERS)

  def numbers_row(numbers):
    ratio = numbers["cancellation_ratio_per_layer"]
    moved = [numbers["input_optimisation"][a]["most_moved_input"] for a in action_names]
    greedy = numbers.get("greedy_return")
    return ([f"{greedy:.1f}" if greedy is not None else "-", f"{numbers['min_param']:.3g}",
             f"{numbers['zero_share']:.1%}", f"{numbers['cancellation_ratio']:.3f}"]
            + [f"{ratio[k]:.3f}" for k in layers]
            + [f"{numbers['cancellation_ratio_with_biases']:.3f}"] + moved)

  header = (["greedy return", "min actor param", "zero params", "cancellation"]
            + [f"cancel. {k}" for k in layers] + ["cancel. with biases"]
            + [f"most moved ({a})" for a in action_names])
  steps, epochs = settings["input_optimisation_steps"], settings["paper_epochs"]
  lines = ["# Explainability of the trained actors", "",
           f"States for the cancellation ratio: {settings['states']}. "
           f"Figures: seed {settings['figure_seed']}.", "",
           "## Mean over seeds", ""]
  lines += _table(["method", "seeds"] + header,
                  [[m, len(n["per_seed"])] + numbers_row(n["mean"]) for m, n in methods.items()])
  lines += ["", f"## Input optimisation: {steps} steps vs the paper's {epochs} epochs", "",
            "Mean over starts and seeds; *converged by* = the last step whose loss change is "
            "at least 1e-6 (the largest over starts and seeds).", ""]
  rows = []
  for method, numbers in methods.items():
    for action in action_names:
      x = numbers["mean"]["input_optimisation"][action]
      rows.append([method, action,
                   f"{x['target_probability_start']:.3f} -> {x['target_probability_result']:.3f}",
                   f"{x[f'loss_after_{epochs}_steps']:.2e}", f"{x['loss_final']:.2e}",
                   x["converged_by_step"] if x["converged_by_step"] < steps else f"not within {steps}"])
  lines += _table(["method", "target", "p(target) start -> end", f"loss after {epochs} steps",
                   f"loss after {steps} steps", "converged by step"], rows)
  lines += _optimisation_lines(methods, action_names)
  lines += _faithfulness_lines(results)
  lines += ["", "## Per seed", ""]
  lines += _table(["method", "seed"] + header,
                  [[m, n["seed"]] + numbers_row(n) for m, x in methods.items() for n in x["per_seed"]])
  lines += ["", "## Definitions", "",
            "- *min actor param*, *zero params*: over every actor kernel and bias; exactly-zero "
            "parameters are dead synapses.",
            "- *cancellation*: over the states, the terms `input_i * W_ij` of every layer (inputs: "
            "the observation, then the ReLU2 responses), `sum |negative terms| / sum |all terms|`, "
            "pooled over states, units and layers (per layer in the `cancel.` columns). Biases are "
            "not terms; *with biases* counts each bias as one more term per unit and state. "
            "A non-negative actor on non-negative inputs scores exactly 0.",
            f"- *most moved*: the input whose mean |optimised - start| over the starts is largest, "
            f"after {steps} SGD steps (lr {settings['input_optimisation_lr']}) chained with ASGA "
            "(reflection at 0) and clipping at 1, minimising the MSE between the policy and the "
            "one-hot action. An input pushed toward 0 settles at lr * gradient / 2 (the "
            "reflection's fixed point), not at 0.",
            "- *state share*, *parts for 90% (paper)*: the decision margin (the chosen action's output "
            "minus the other's) is, on a state, exactly a sum of one part `x_i J_i` per input and a rest "
            "(biases and the constants of units at 0 or at ReLU2's cap); the state share is "
            "`sum |input parts| / (sum |input parts| + |rest|)` (0: the decision ignores the state). "
            "*Parts for 90%* of an explanation: how many attributions, largest |.| first, hold 90% of "
            "their absolute mass. The margin's parts are differences of two logits' parts: they can be "
            "negative even in a non-negative actor.",
            "- *parts against the baseline*: `(x_i - b_i) J_i` on x's linear piece; with the *piece change* "
            "`f_x(b) - f(b)` (x's affine piece extrapolated to b, less the network at b) they sum to "
            "`m(x) - m(b)` exactly. *b in x's piece*: the share of states where every unit is in the same "
            "ReLU2 piece at x and b (the piece change is 0 and the parts are IG's exact values); "
            "*piece-change share*: `|piece change| / (sum |parts| + |piece change|)`.",
            "- *Shapley values*: exact baseline Shapley values (all 16 coalitions; a coalition takes x's "
            "inputs, the rest the baseline's) of the margin and of the chosen action's probability; they "
            "sum to `f(x) - f(b)` (*Shapley error*: the largest miss). *IG*: integrated gradients of the "
            "margin (64 midpoint steps) from 0 and from the baseline; *IG error*: `|sum IG - (m(x) - m(ref))|`.",
            "- *deletion* (Samek et al. 2017) and *insertion*, most evidence for the chosen action first: "
            "the first k inputs replaced by the baseline, or put back from the state into the baseline; "
            "the chosen action's probability is watched (a Q-network: its margin). *Normalised*: the "
            "mean drop (rise) over the states divided by their mean |f(x) - f(b)|, averaged over k = 1..3 "
            "(k = 0 and 4 are the same for every order): a ratio of means, so a state that hardly differs "
            "from the baseline weighs little instead of dividing by a number near 0; NaN where the mean "
            f"|f(x) - f(b)| is below {settings.get('near_zero_change', 0.01)} (*near-zero share*: the states "
            "whose own change is below it). "
            "*AOPC (unnormalised)*: the mean drop over k = 0..4, the earlier number. *random*: the mean "
            "over all 24 orders, exact.",
            "- *rank agreement with Shapley*: Spearman's rho between an explanation and the Shapley values "
            "of the margin, mean over states (states where either is constant left out).",
            "- Inputs in [-1, 1] (`--observation-range symmetric`) are read as `(x + 1) / 2` with the "
            "first layer rewritten to match (`2 W`, `c - sum_i W_i`): the same decisions and weight "
            "signs, and non-negative inputs, which the part-based reading and the cancellation ratio "
            "need (a negative input makes a non-negative weight's evidence negative).",
            "- Figure 2 states: " + "; ".join(f"{k} = {tuple(v)}" for k, v in
                                              settings["figure_states"].items())
            + " (cart position, cart velocity, pole angle, pole angular velocity).", ""]
  return "\n".join(lines)
