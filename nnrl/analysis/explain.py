"""Explainability analysis of trained actors: the paper's Figures 2 and 3, and numbers.

:func:`explain_run` (which the trainer and ``python -m nnrl.explain runs/<name>`` call) writes
under ``runs/<name>/explain/``:

* ``part_based_<method>.png`` (Figure 2) and ``part_based.png`` (the first method): for the
  env's constructed states (``nnrl.settings.envs.EnvSpec.figure_states``; the cart-pole's: pole
  falling to the front and to the rear), the observation, each layer's response, the action
  probabilities, and the three weight matrices (biases omitted from the figure, as in the
  paper). An env without such states gets no Figure 2.
* ``input_optimisation_<method>.png`` (Figure 3) and ``input_optimisation.png``: the frozen
  actor's input optimised toward each action, from 0.5 everywhere and two N(0.5, 0.2) starts.
* ``explain.json`` and ``explain.md``: per method and seed, the minimum actor parameter,
  the share of exactly-zero actor parameters, the cancellation ratio on greedy-rollout
  states, the input the optimisation moves most for each action and whether it is the input
  with the largest Shapley values, and how faithful and how compact each explanation is
  (``nnrl.analysis.faithfulness``: the paper's parts, the parts against the baseline,
  integrated gradients from 0 and from the baseline, exact Shapley values, a random order;
  deletion and insertion, normalised AOPC, compactness, rank agreement with Shapley; methods
  and explanations compared paired over seeds).
* ``deletion.png``: per method, every explanation's normalised deletion and insertion curves.

This module is the numbers of each method (:func:`analyse_method`) and the orchestrator that
reads a run and writes them (:func:`explain_run`). What it measures is defined where it is
computed: the cancellation ratio and the network's layer responses in
``nnrl.analysis.decomposition``, the explanations in ``nnrl.analysis.attribution`` and
``nnrl.analysis.faithfulness``, Figure 3's input optimisation in
``nnrl.analysis.input_optimisation``, the figures and explain.md in ``nnrl.analysis.plots``.

* A run trained on observations in [-1, 1] (``--observation-range symmetric``) is read as the
  same actor on ``(x + 1) / 2`` in [0, 1] (``attribution.unit_range_params``): the part-based
  reading, the cancellation ratio and the input optimisation's box all assume non-negative
  inputs (an input below 0 turns a non-negative weight's evidence negative), and with the map
  the decisions, the weights' signs, the baseline 0.5 (= 0, centred) and the figures' states
  keep their meaning. The rollouts run the trained actor in the run's own env.

References:
  Kirtas et al., "Using Part-based Representations for Explainable Deep Reinforcement
  Learning", ECML PKDD 2023 (arXiv:2408.11455), Section 5, Figures 2 and 3.
"""

from __future__ import annotations

import functools
import os
import shutil
import sys
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from nnrl import policy
from nnrl.analysis import attribution, faithfulness
from nnrl.analysis.decomposition import cancellation_ratio, layer_responses
from nnrl.analysis.defaults import INPUT_LR, INPUT_STEPS
from nnrl.analysis.input_optimisation import CONVERGED_DELTA, PAPER_EPOCHS, input_optimisation, input_starts
from nnrl.analysis.plots import markdown_report, plot_deletion_curves, plot_input_optimisation, plot_part_based
from nnrl.networks import ACTOR_LAYERS, Actor
from nnrl.runs import run_folder
from nnrl.runs.trained_run import TrainedRun

# A mean input change below this (0.1% of the observation range) is not named as "moved".
MOVED_THRESHOLD = 1e-3
# A seed whose greedy return reaches this share of the best seed's balances (balanced_return).
BALANCED_SHARE = 0.9


def balanced_return(methods: dict) -> float:
  """The greedy return from which a seed counts as balancing: BALANCED_SHARE of the best seed's.

  ``methods``: explain.json's "methods" (each with "per_seed" entries holding "greedy_return").
  Every actor is rolled out from the same starts, and some of those no policy saves, so the best
  seed's return, not ``max_steps``, is what balancing reaches there.
  """
  return BALANCED_SHARE * max(n["greedy_return"] for numbers in methods.values() for n in numbers["per_seed"])


def parameter_stats(actor_params: dict) -> dict[str, jax.Array]:
  """{"min_param": [], "zero_share": []} over all actor kernels and biases."""
  flat = jnp.concatenate([jnp.ravel(leaf) for leaf in jax.tree.leaves(actor_params)])
  return {"min_param": jnp.min(flat), "zero_share": jnp.mean(flat == 0.0)}


def greedy_rollout_states(env, actor_params: dict, key: jax.Array, episodes: int,
                          max_steps: int) -> tuple[jax.Array, jax.Array]:
  """States the greedy (argmax) actor visits in the unbatched env ``env`` (nnrl.policy.rollout).

  ``max_steps``: the run's time limit (``TrainedRun.env_config().episode_length``).

  Returns:
    (observations [episodes, max_steps, obs], alive [episodes, max_steps]: 1 where the
    observation is one the actor acted on before its episode terminated).
  """
  trajectory = policy.rollout(env, Actor(num_actions=env.action_size), actor_params, key, episodes, max_steps)
  return trajectory.obs, trajectory.alive


@functools.partial(jax.jit, static_argnames=("num_actions", "steps", "probability", "symmetric"))
def _method_arrays(actor_params, states, mask, starts, lr, baseline, num_actions, steps, probability, symmetric):
  """All the arrays of `analyse_method` in one compiled program, vmapped over seeds."""
  def one_seed(trained, seed_states, seed_mask):
    params = attribution.unit_range_params(trained) if symmetric else trained
    seed_states = attribution.to_unit_range(seed_states) if symmetric else seed_states
    return {"stats": parameter_stats(trained),
            "ratios": cancellation_ratio(params, seed_states, seed_mask),
            "ratios_with_biases": cancellation_ratio(params, seed_states, seed_mask, True),
            "optimised": input_optimisation(params, starts, num_actions, steps, lr),
            "faithfulness": faithfulness.faithfulness_arrays(
                params, seed_states.reshape(-1, seed_states.shape[-1]), baseline, probability)}
  return jax.vmap(one_seed)(actor_params, states, mask)


def _most_moved(mean_abs_change: np.ndarray, observation_names) -> str:
  """Name of the input with the largest change [4], or "none" if nothing moved visibly."""
  if np.max(mean_abs_change) < MOVED_THRESHOLD:
    return "none"  # e.g. a saturated actor: zero gradient, argmax would name input 0
  return observation_names[int(np.argmax(mean_abs_change))]


def _against_shapley(moved: np.ndarray, importance: np.ndarray, observation_names) -> dict[str, Any]:
  """Figure 3's most moved input [inputs] of one seed and action beside its Shapley ranking [inputs].

  Returns {"shapley_top_input": the input of the largest mean |Shapley value of the margin|,
  "agrees_with_shapley": whether it is the most moved one, "rank_agreement_with_shapley":
  Spearman's rho of the mean |change| and the mean |Shapley value| over the inputs}.
  """
  top = observation_names[int(np.argmax(importance))]
  return {"shapley_top_input": top, "agrees_with_shapley": _most_moved(moved, observation_names) == top,
          "rank_agreement_with_shapley": faithfulness.rank_agreement(moved[None], np.asarray(importance)[None])}


def analyse_method(actor_params: dict, states: jax.Array, mask: jax.Array, starts: jax.Array,
                   steps: int, lr: float, observation_names, action_names,
                   baseline=attribution.DEFAULT_BASELINE, outputs: str = "logits",
                   symmetric: bool = False) -> dict[str, Any]:
  """Numbers of one method, every leaf of actor_params with a leading seed axis [S, ...].

  Args:
    states: [S, ..., 4] states per seed; mask: [S, ...] their weights.
    starts: [R, 4] input-optimisation starts shared by all seeds.
    baseline: the deletion and integrated-gradients baseline, one value or one per input.
    outputs: the network's output kind (``TrainedRun.acting_params``): deletion watches the
      chosen action's probability for "logits", the decision margin otherwise.
    symmetric: the states are in [-1, 1]: read the actor on [0, 1] (module docstring); starts
      and baseline are in [0, 1] either way.

  Returns:
    {"per_seed": [one dict per seed], "mean": the seed mean, "explanation_differences"
    (``faithfulness.explanation_differences``)}, and "_optimisation" (the raw arrays of
    `input_optimisation`, leading seed axis) for the figures.
  """
  baseline = jnp.broadcast_to(jnp.asarray(baseline, jnp.float32), (len(observation_names),))
  arrays = jax.tree.map(np.asarray, _method_arrays(actor_params, states, mask, starts, lr, baseline,
                                                   len(action_names), steps, outputs == "logits", symmetric))
  faithful = arrays["faithfulness"]
  flat_mask = np.asarray(mask).reshape(np.shape(mask)[0], -1)
  stats, ratios, optimised = arrays["stats"], arrays["ratios"], arrays["optimised"]
  ratios_with_biases = arrays["ratios_with_biases"]
  # Mean |change| per input [S, A, 4], averaged over the starts.
  moved = np.mean(np.abs(optimised["results"] - optimised["starts"][:, :, None]), axis=1)
  losses = optimised["losses"]
  deltas = np.abs(np.diff(losses, axis=-1)) >= CONVERGED_DELTA  # [S, R, A, steps]
  # Last step whose loss change is >= CONVERGED_DELTA: 0 if none, `steps` if still changing.
  last_big = np.where(deltas.any(-1), deltas.shape[-1] - np.argmax(deltas[..., ::-1], -1), 0)
  states_used = np.asarray(jnp.sum(mask.reshape(mask.shape[0], -1), -1))

  def seed_numbers(s):
    faithful_numbers = faithfulness.summarise(jax.tree.map(lambda v: v[s], faithful), flat_mask[s])
    importance = faithful_numbers.get("shapley_importance")
    return {
        "seed": s, "min_param": float(stats["min_param"][s]),
        "zero_share": float(stats["zero_share"][s]),
        "cancellation_ratio": float(ratios["total"][s]),
        "cancellation_ratio_per_layer": {k: float(ratios[k][s]) for k in ACTOR_LAYERS},
        "cancellation_ratio_with_biases": float(ratios_with_biases["total"][s]),
        "num_states": int(states_used[s]),
        "faithfulness": faithful_numbers,
        "input_optimisation": {
            action: {
                "most_moved_input": _most_moved(moved[s, a], observation_names),
                "mean_abs_change": dict(zip(observation_names, moved[s, a].round(6).tolist())),
                "target_probability_start": float(optimised["start_probabilities"][s, :, a].mean()),
                "target_probability_result": float(optimised["result_probabilities"][s, :, a].mean()),
                f"loss_after_{PAPER_EPOCHS}_steps": float(losses[s, :, a, PAPER_EPOCHS].mean()),
                "loss_final": float(losses[s, :, a, -1].mean()),
                "converged_by_step": int(last_big[s, :, a].max()),
                **(_against_shapley(moved[s, a], importance, observation_names) if importance else {}),
            } for a, action in enumerate(action_names)},
    }

  per_seed = [seed_numbers(s) for s in range(len(states_used))]
  mean = {key: float(np.mean([n[key] for n in per_seed])) for key in per_seed[0]
          if isinstance(per_seed[0][key], float)}
  mean["faithfulness"] = faithfulness.mean_over_seeds([n["faithfulness"] for n in per_seed])
  mean["cancellation_ratio_per_layer"] = {
      k: float(np.mean([n["cancellation_ratio_per_layer"][k] for n in per_seed])) for k in ACTOR_LAYERS}
  mean["input_optimisation"] = {}
  count = lambda names: {name: names.count(name) for name in (*observation_names, "none") if name in names}
  for a, action in enumerate(action_names):
    seeds = [n["input_optimisation"][action] for n in per_seed]
    summary = mean["input_optimisation"][action] = {
        key: float(np.mean([x[key] for x in seeds])) for key in seeds[0]
        if isinstance(seeds[0][key], float) and key != "rank_agreement_with_shapley"}
    summary["converged_by_step"] = max(x["converged_by_step"] for x in seeds)
    summary["mean_abs_change"] = dict(zip(observation_names, moved[:, a].mean(0).round(6).tolist()))
    # Most moved over starts and seeds together, not the mode of the per-seed names.
    summary["most_moved_input"] = _most_moved(moved[:, a].mean(0), observation_names)
    # Figure 3 over seeds: how often each input is the most moved, and how often that is Shapley's first.
    summary["most_moved_counts"] = count([x["most_moved_input"] for x in seeds])
    compared = [x for x in seeds if "agrees_with_shapley" in x]
    if compared:
      summary["shapley_top_counts"] = count([x["shapley_top_input"] for x in compared])
      summary["agreement_with_shapley_share"] = float(np.mean([x["agrees_with_shapley"] for x in compared]))
      summary["rank_agreement_with_shapley"] = float(faithfulness.nan_mean(
          [x["rank_agreement_with_shapley"] for x in compared]))
  return {"per_seed": per_seed, "mean": mean,
          "explanation_differences": faithfulness.explanation_differences(per_seed), "_optimisation": optimised}


def explain_run(run_dir: str, out_dir: str | None = None, methods=None, *, states=None,
                seed: int = 0, episodes: int = 16, steps: int = INPUT_STEPS, lr: float = INPUT_LR,
                key: int = 0, baseline=attribution.DEFAULT_BASELINE) -> dict:
  """Writes the explainability figures and numbers of a run (see the module docstring).

  Args:
    run_dir: the run folder (``config.json``, ``params/<method>/``).
    out_dir: where to write; default ``<run_dir>/explain``.
    methods: the methods to analyse; default all of the run's ``config["methods"]``.
      A method without a params folder is skipped with a warning line on stderr.
    states: observations [N, 4] in the run's observation range on which to measure every actor;
      None (default) rolls out each actor greedily in the run's env instead.
    seed: the seed whose actor the figures show.
    episodes: greedy rollout episodes per actor (each up to the run's episode length).
    steps, lr: input optimisation steps and learning rate.
    key: PRNG seed of the rollouts and of the random input-optimisation starts.
    baseline: the faithfulness measures' baseline (nnrl.analysis.faithfulness), one value in
      [0, 1] or one per input; default 0.5, the centred, still, upright state (on a [-1, 1]
      run: in its inputs mapped to [0, 1], so 0.5 is still that state).

  Returns:
    The content of ``explain.json`` ({} if no method had parameters; nothing is written).

  Raises:
    nnrl.runs.trained_run.Refused: ``run_dir`` is not an nnrl run folder.
  """
  run = TrainedRun.open(run_dir)
  # [-1, 1] inputs are read as the same actor on [0, 1] (module docstring), not refused or warned about.
  env_config, env_spec = run.env_config(), run.env_spec()
  symmetric = env_config.observation_range == "symmetric"
  methods = list(run.methods) if methods is None else list(methods)
  actors, outputs_of = {}, {}
  for method in methods:
    try:
      # A dueling DQN's explained network is its advantage stream (nnrl.agents.dqn).
      acting, outputs_of[method] = run.acting_params(method)
      actors[method] = jax.tree.map(jnp.asarray, acting)
    except FileNotFoundError as error:
      print(f"nnrl.explain: warning: skipping {method}: {error}", file=sys.stderr)
  if not actors:
    print(f"nnrl.explain: warning: no trained actor in {run_dir}; nothing written", file=sys.stderr)
    return {}

  observation_names, action_names = env_spec.observation_names, env_spec.action_names
  rollout_key, start_key = jax.random.split(jax.random.key(key))
  starts = input_starts(start_key, len(observation_names))
  if states is None:
    env_kwargs, max_steps = env_config.settings(), env_config.episode_length
    env = run.make_env()
    rollout = jax.jit(jax.vmap(lambda p: greedy_rollout_states(env, p, rollout_key, episodes, max_steps)))
  out_dir = os.path.join(run_dir, "explain") if out_dir is None else out_dir
  os.makedirs(out_dir, exist_ok=True)

  results = {"settings": {
      "states": (f"greedy rollouts of each actor, {episodes} episodes x up to {max_steps} steps"
                 f" ({env_kwargs or 'default env'})" if states is None else f"{len(states)} given states"),
      "biases_in_cancellation_ratio": False, "input_optimisation_steps": steps,
      "input_optimisation_lr": lr, "input_optimisation_starts": np.asarray(starts).round(4).tolist(),
      "paper_epochs": PAPER_EPOCHS, "figure_seed": seed,
      "faithfulness_baseline": np.broadcast_to(np.asarray(baseline, np.float64), (len(observation_names),)).tolist(),
      "integrated_gradients_steps": attribution.IG_STEPS, "near_zero_change": faithfulness.NEAR_ZERO,
      "observation_range": "symmetric" if symmetric else "unit",
      "inputs_read_as": "(x + 1) / 2 in [0, 1], the first layer rewritten to match" if symmetric else "x in [0, 1]",
      "figure_states": dict(env_spec.figure_states)},
      "methods": {}}
  for index, (method, actor_params) in enumerate(actors.items()):
    num_seeds = jax.tree.leaves(actor_params)[0].shape[0]
    if states is None:
      method_states, mask = rollout(actor_params)
    else:
      method_states = jnp.broadcast_to(jnp.asarray(states, jnp.float32), (num_seeds,) + np.shape(states))
      mask = jnp.ones(method_states.shape[:-1])
    numbers = analyse_method(actor_params, method_states, mask, starts, steps, lr,
                             observation_names, action_names, baseline, outputs_of[method], symmetric)
    optimised = numbers.pop("_optimisation")
    if states is None:
      lengths = np.asarray(jnp.sum(mask, -1))  # [S, episodes]: the greedy episode returns
      for s, per_seed in enumerate(numbers["per_seed"]):
        per_seed["greedy_return"] = float(lengths[s].mean())
      numbers["mean"]["greedy_return"] = float(lengths.mean())
    results["methods"][method] = numbers

    shown = min(seed, num_seeds - 1)
    seed_params = jax.tree.map(lambda leaf: leaf[shown], actor_params)
    seed_params = attribution.unit_range_params(seed_params) if symmetric else seed_params  # the figures' [0, 1] states
    names = {"observation_names": observation_names, "action_names": action_names}
    title = f"{method}, seed {shown}"
    paths = []
    if env_spec.figure_states:  # Figure 2: the env's constructed states (none: no figure)
      figure_states = jnp.asarray(list(env_spec.figure_states.values()))
      responses = jax.tree.map(np.asarray, layer_responses(seed_params, figure_states))
      paths.append(os.path.join(out_dir, f"part_based_{method}.png"))
      plot_part_based(jax.tree.map(np.asarray, seed_params), responses, tuple(env_spec.figure_states), paths[-1],
                      outputs=outputs_of[method], title=title, **names)
    paths.append(os.path.join(out_dir, f"input_optimisation_{method}.png"))
    plot_input_optimisation(jax.tree.map(lambda x: x[shown], optimised), paths[-1],
                            title=title, paper_epochs=PAPER_EPOCHS, **names)
    if index == 0:
      for path in paths:
        shutil.copyfile(path, path.replace(f"_{method}.png", ".png"))

  results["faithfulness_comparisons"] = faithfulness.compare(results["methods"])
  if states is None:  # only the seeds that balance, in both methods
    # A seed balances when its greedy return is within BALANCED_SHARE of the best any actor reaches
    # from the same starts, not when every episode lasts max_steps: some starts no policy saves (a
    # pole leaning 0.04 rad forward with the cart already moving outruns the wheels' speed limit:
    # every tuned actor's episode ends at step 45 there, measured).
    results["balanced_return"] = balanced_return(results["methods"])
    results["faithfulness_comparisons_balanced_seeds"] = faithfulness.compare(results["methods"],
                                                                              results["balanced_return"])
  plot_deletion_curves(results, os.path.join(out_dir, "deletion.png"))
  run_folder.write_json_atomic(os.path.join(out_dir, "explain.json"), results)
  run_folder.write_atomic(os.path.join(out_dir, "explain.md"), markdown_report(results, action_names))
  return results
