"""Videos of trained agents: ``render`` (rollout, frames, encoding), ``scene`` (MuJoCo's renderer
or a matplotlib sketch) and ``panel`` (the part-based explanation beside each frame)."""
