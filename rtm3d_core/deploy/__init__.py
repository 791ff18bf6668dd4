"""Model files: RTM3D checkpoints (``checkpoint``), ONNX export and int8 quantisation, and the import of
the authors' released KITTI networks (``km3d``). Imports ``core`` and ``model``."""
