# Parameters of the stent_instantiation graph (stent-instantiation bringup --params FILE,
# or ros2 run stent_instantiation <node> --ros-args --params-file FILE).
# "/**" matches every node in any namespace; "/**/<node>" one node. A parameter's type
# comes from its default: write 1.0, not 1, for a double.
/**:
  ros__parameters:
    design_file: fenestrated        # design YAML path or shipped name
    carm_file: flat_panel_512       # C-arm YAML path or shipped name (start value; the
                                    # view from /tf_static wins, then fluoro/carm messages;
                                    # a frame's CameraInfo wins for the intrinsics)
    diagnostics_period_s: 1.0
    source_frame: xray_source       # frame id of the X-ray source (REP 103 optical axes) when
                                    # the input image's header.frame_id is empty
    isocenter_frame: carm_isocenter
    hardware_id: ""                 # diagnostics hardware_id ("" = the C-arm's name)
    autostart: true                 # configure and activate at start-up; false: stay
                                    # unconfigured for a lifecycle manager (read-only;
                                    # launch: lifecycle:=manual, bringup --lifecycle)

/**/fluoro_ingest:
  ros__parameters:
    image_qos: sensor_data          # sensor_data (matches any publisher) | reliable
    queue_depth: 10                 # keep-last: a full queue overwrites the oldest
    check_size: true                # refuse frames whose size differs from the C-arm's
    max_in_flight: 3                # frames in the graph before new ones are dropped
    in_flight_timeout_s: 0.5
    min_dynamic_range: 0.000001     # below: all-black / constant frame, refused
    marker_polarity: bright         # bright: log image | dark: markers dark | transmission: raw counts
    camera_info_required: false     # true: reject a frame without a CameraInfo of its stamp
                                    # (false: the configured C-arm's intrinsics)
    camera_info_tolerance_px: 0.5   # CameraInfo fx/fy/cx/cy further than this from the
                                    # C-arm's: a WARN diagnostic (the CameraInfo is used)
    camera_info_wait_s: 0.1         # an image waits this long for its CameraInfo (drivers
                                    # send the image first); 0: never. No wait without publisher

/**/marker_segmentation:
  ros__parameters:
    detector: onnx                  # onnx (shipped Focal U-Net) | classical
    model_path: ""                  # "" = the shipped model
    shape_classifier: ""            # shape-coded designs: default (shipped) | a file | "" none
    threshold: 0.0                  # 0 = the model's own detection threshold
    resample: true                  # detect at the detector's pixel size (C-arm off by > 1.2 x)
    intra_op_threads: 2
    onnx_spinning: false            # idle onnxruntime threads busy-wait (faster alone)
    min_markers: 4
    max_markers: 200                # more: noise-only frame or wrong polarity, refused (0: no limit)

/**/segment_pose:
  ros__parameters:
    output_frame: xray_source       # xray_source | carm_isocenter
    warm_start: true                # classification starts from the previous frame
    tracking: true                  # lock on and track the stream (docs/tracking.md)
    tracking_max_gap_s: 0.5         # a longer or backwards stamp gap resets the tracker
    radial_scale: true              # estimate each segment's radial compression with its pose
    smoothing_window: 1             # poses averaged per segment (1 = none)
    jump_threshold_mm: 5.0
    jump_threshold_deg: 10.0
    publish_ambiguous: false        # true: ambiguous segments' poses too (default false: ok only)
    failed_encoding: omit           # omit (NaN-free, status pose_index maps entries) | "nan" | zero

/**/graft_mesh:
  ros__parameters:
    mesh_height_step_mm: 4.0        # published graft mesh resolution
    mesh_angle_step_deg: 6.0
    mesh_period_s: 0.2              # least time between mesh messages (0 = every frame)
    stent_wire_stride: 8
