"""Core types and geometry, shared by every stage: the configuration, box geometry, how quantities are
encoded for the network, the detection type, the input transform, the training camera and its mismatch
check, numeric precision, atomic writes and the data-domain marker. Imports nothing else of rtm3d_core
but ``kitti`` (file formats)."""
