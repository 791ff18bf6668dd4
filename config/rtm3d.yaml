# Parameters of the rtm3d node (rtm3d_core/inference/settings.py has the table with ranges and descriptions).
# rtm3d-replay, rtm3d-detect and rtm3d-demo take this file too (--params-file): the same boxes.
# "/**" applies them to the node whatever its namespace or name remap.
/**:
  ros__parameters:
    # RTM3D checkpoint (.pt), ONNX export (.onnx, rtm3d-export) or a file of the authors' KITTI-trained
    # KM3D release (.pth, as downloaded; README "Real weights"). "" = the demo model installed as
    # share/rtm3d_ros/models/rtm3d_demo.pt (trained on synthetic scenes only).
    checkpoint: ""
    # Network runtime: auto (by the checkpoint's extension), torch or onnxruntime (read-only).
    backend: "auto"
    # 'cpu', 'cuda' or 'cuda:N' (read-only: set at start).
    device: "cpu"
    # auto = bf16 + channels_last on a CPU with AMX/AVX512-BF16, the GPU's AMP dtype on CUDA,
    # else fp32; or fp32 / bf16 / fp16 (CUDA) (read-only: set at start).
    precision: "auto"
    # Camera height above the road (m) for the solver's ground-plane prior: 0 = the checkpoint's
    # (measured from its training labels), > 0 = this rig's, < 0 = off (read-only).
    camera_height: 0.0
    # Estimate each image's ground height from its own objects around camera_height (the camera
    # moves by centimetres with suspension and load); false = the fixed plane (read-only).
    ground_per_image: true
    # Second network pass on the view's centre at this zoom for objects beyond far_field_depth (m):
    # their depth error halves, the network time nearly doubles; 0 = one pass (read-only).
    far_field_zoom: 2.0
    far_field_depth: 25.0
    # Which frames get it: every (each with a far candidate), every_k (every far_field_every-th frame),
    # tracks (where the tracks expect a far object; needs tracking) (read-only).
    far_field_schedule: "every"
    far_field_every: 2
    # Filter the ground plane over frames (moved with the ego motion when odom_topic gives it); needs
    # ground_per_image (read-only).
    ground_filter: false
    # focal = resample each image to the focal length the model was trained at, with the training
    # camera's rows (the width follows from the camera, at most max_input_size [w, h]); focal_full =
    # the same, every row kept (up to max_input_size); off = fit into the model's input size as in
    # training (read-only).
    camera_normalization: "focal"
    max_input_size: [1280, 384]
    # Run-time changeable (ros2 param set /rtm3d score_threshold 0.5):
    # Thresholds: -1 = the checkpoint's own (the paper's 0.4 / 0.1 for the shipped models).
    score_threshold: -1.0     # [0, 1] minimum centre-heatmap score
    keypoint_threshold: -1.0  # [0, 1] minimum keypoint confidence for the 3D solver
    max_detections: 100       # [1, 1000] per frame, best first
    # Only these classes (names of the checkpoint's classes). ROS 2 YAML cannot write an empty
    # string array (it arrives unset), so "all classes" is spelt by leaving this out:
    # classes: ["Car", "Pedestrian"]
    marker_lifetime: 0.0      # seconds, 0 = until the next frame's markers replace them
    publish_debug_image: true # drawn only while debug_image has subscribers
    debug_keypoints: false    # also draw each detection's 9 keypoints on debug_image
    # Frames too dark, flat, over-exposed or covered to detect in: an empty array (false: detect anyway).
    suppress_bad_images: true
    # A frame darker, brighter or flatter than the training images (half exposure, fog) is mapped back
    # to their median brightness and contrast first; frames inside their range are untouched (read-only).
    exposure_normalization: true
    # Track the boxes over frames and publish the confirmed tracks on 'tracks' (Detection3D.id = track id)
    # and, with their velocities, on 'tracked_objects' (rtm3d_msgs/TrackedObject3DArray); rviz markers of
    # them (labels, velocity arrows, trails) on 'track_markers' while someone subscribes. 'detections' stays
    # per frame either way; false saves a few ms a frame (tracker 1.4 ms, each track array ~3 ms at 30 tracks).
    tracking: true
    # With tracking: the ego's nav_msgs/Odometry (e.g. "/odom") for velocities over ground; "" = none,
    # velocities relative to the camera (read-only).
    odom_topic: ""
    # [x, y, z, roll, pitch, yaw] (m, rad, fixed axes as URDF / tf2_echo) of the image's optical frame in
    # the odometry's child_frame_id (e.g. base_link); unused when child_frame_id is the image's frame_id.
    # A parameter since this pip ROS has no tf2_ros. Default: a forward-looking camera at the child frame's
    # origin (REP 103 optical frame: roll -pi/2, yaw -pi/2) (read-only).
    camera_mount: [0.0, 0.0, 0.0, -1.5707963267948966, 0.0, -1.5707963267948966]
    # Points in each track's trail on track_markers (its last filtered centres); 0 = no trails (read-only).
    track_trail_length: 20
    # The x, z variances of a track's box and its velocity variance are the filter's times these: the filter
    # takes detection errors for white, a monocular model's persist over frames (README, Tracking) (read-only).
    track_position_variance_scale: 6.5
    track_velocity_variance_scale: 2.0
    # Cars are also updated with how far their box moved between frames, fitted to the optical flow of its
    # pixels: a range-rate cue independent of the network's depth (README, Tracking); false = the boxes
    # alone (read-only).
    track_flow: true
    # Subscribe to <image>/compressed (CompressedImage) instead of <image> (read-only).
    compressed: false
    # rtm3d_lifecycle_node only: configure + activate by itself (default: wait for ChangeState calls).
    # autostart: false
    # QoS of the inputs (default: sensor data = best effort, depth 5) can be overridden, e.g.:
    # qos_overrides:
    #   /rtm3d/image:
    #     subscription:
    #       reliability: reliable
    #       depth: 1
