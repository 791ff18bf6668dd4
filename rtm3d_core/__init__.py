"""RTM3D library, one stage per subpackage in the paper's order (imports run one way, down this list):

* ``core`` - configuration, geometry, encodings, the Detection type, the input transform, training camera
* ``kitti`` - KITTI file formats;  ``model`` - the network
* ``solver`` - the keypoint fit of paper §3.2, its covariance, the ground height
* ``deploy`` - checkpoints, ONNX export, quantisation, the authors' KITTI release
* ``inference`` - decoding, far field, exposure, image quality, runners, the Detector, settings, pipeline
* ``evaluation`` - the KITTI metric;  ``training`` - data, augmentation, targets, losses, training loop
* ``tracking`` - 3D multi-object tracking of the boxes over frames (Kalman filters, gated assignment)
* ``synth`` - the synthetic scene generator;  ``cli`` - the command-line tools
"""
