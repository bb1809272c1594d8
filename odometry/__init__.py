"""Planar odometry from the four detector signals and a gyro, for any speed decoder.

Recordings (``logs``), pre-processing (``signal_proc``), the speed-decoder protocol
(``decoder``), the pipeline recording -> trajectory (``pipeline``), gyro fusion (``fusion``),
metrics (``metrics``), baselines (``baselines``). Depends on ``optics`` only.
"""
