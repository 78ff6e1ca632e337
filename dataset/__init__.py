"""From recordings to benchmark splits.

Clock fits and synchronisation (:mod:`.camera_sync` and the modules it orchestrates), the
timeline of a recording's samples, exposure motion, PSFs, the §3.3 blur measure, ground-truth
corners, export (:mod:`.export`), the HDF5 split writer, loader and validator, and building every
split from the virtual rig. Imports :mod:`lbds.schemas` and :mod:`lbds.acquire`.
"""
