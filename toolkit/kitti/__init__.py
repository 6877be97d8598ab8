"""KITTI: the benchmark's test set (93 samples from the raw drives with odometry poses and the
annotated depth) and the Eigen dense-depth test set, built from the official downloads.
See docs/kitti.md."""
