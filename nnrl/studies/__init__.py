"""Reproduction studies: a TOML spec of factors and levels, run as ordinary nnrl run folders.

``spec`` parses and checks a spec and expands its design into cells; ``runner`` runs every
cell through ``python -m nnrl.train`` (skipping finished cells, resuming the one in
progress); ``aggregate`` holds rliable's estimators; ``report`` writes ``study.md``,
``study.csv`` and the figures. The command line is ``python -m nnrl.study``.
"""
