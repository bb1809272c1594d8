"""codesign: learning only. Data and synthetic trajectories, TartanGround, the TCN, joint
training of masks and decoder, ablations, the analytical decoder and the trained-run loader.
Imports optics and scenes (docs/architecture.md); evaluation lives in mvio.evaluation."""
