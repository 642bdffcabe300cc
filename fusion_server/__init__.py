"""DPS fusion server: exact out-of-order multi-target Kalman tracking of heterogeneous Gaussian measurements.

Roles (one per module): :mod:`motion` (F, Q), :mod:`measurement_models` (h, H by detection kind),
:mod:`kalman` (predict/update), :mod:`imm` (CV + near-constant-position mixing), :mod:`oosm` (history window
and checkpoints), :mod:`tracker` (gating, GNN, initiation, deletion), :mod:`score` (GOSPA and friends),
:mod:`replay` (offline), :mod:`service` (the bus process), :mod:`cli`. Paper: 002 Sec. 5.
"""
