"""Datasets generated with the real simulators (PushT, PointMaze, MuJoCo locomotion).

Each generator is a function writing an :class:`~dmzoo.data.store.EpisodeStore` with a data card;
:mod:`dmzoo.data.generate.registry` maps dataset names to them for ``make_dataset.py`` and
``dmzoo data make``.
"""
