"""RTM3D library: geometry, network, targets, losses, decoding, solver, KITTI IO, evaluation."""
