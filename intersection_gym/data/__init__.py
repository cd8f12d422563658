"""Demonstrations and recorded trajectories in the env's own observation/action format.

* :mod:`intersection_gym.data.dataset`: the on-disk format (Minari, HDF5), its metadata and the 7:3 split.
* :mod:`intersection_gym.data.expert`: the simulator's own driver as the demonstrator, and :func:`collect`.
* :mod:`intersection_gym.data.interaction` and :mod:`intersection_gym.data.ngsim`: converters of the INTERACTION
  and NGSIM trajectory files, through :mod:`intersection_gym.data.trajectories` (what both share).
* :mod:`intersection_gym.data.adapters`: the datasets as d3rlpy's ``MDPDataset``, imitation's ``Trajectory`` list or
  flat transition arrays.

See ``docs/datasets.md``. Nothing here downloads anything: the real datasets are files the user already has.
"""
