"""Generating preference datasets: :mod:`~.config` (every parameter, the presets), :mod:`~.collect` (the steps),
:mod:`~.workers` (seeded episodes in processes), :mod:`~.behaviour` (who acts), :mod:`~.teachers` (scores, labels),
:mod:`~.segments` (where segments start), :mod:`~.cache` (generated once, keyed by the parameters).

The function is :func:`sb3_cpl.data.collect` (``sb3_cpl.data.generate.collect.collect``).
"""
