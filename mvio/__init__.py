"""The application layer: the ``mvio`` command line, the demo and its report, and the
evaluation of a trained sensor. It composes the library packages (optics, scenes,
mask_fab, odometry, codesign); none of them imports it."""
