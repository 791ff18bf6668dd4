"""Training: KITTI-layout data, augmentation, targets, losses, the training loop, the solver's
calibration, the training camera measured on a data set, and the oracle outputs (targets -> what a
perfect network would give) the decoder's tests use. The top of the stack: may import every other stage."""
