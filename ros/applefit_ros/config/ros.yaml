# ROS 2 parameters of the applefit nodes (rclpy parameter-file format):
#   python -m applefit_ros.apple_estimator --ros-args --params-file config/ros.yaml
# Each key is declared by its node with the same default; unknown keys are reported in the log.

/**/bag_player:
  ros__parameters:
    bag: ""                          # rosbag2 directory or .mcap/.db3 file
    rate: 1.0                        # playback speed factor
    loop: false
    restamp: false                   # shift stamps so the first message is "now" (latency tests)
    color_topic: /camera/camera/color/image_raw
    depth_topic: /camera/camera/aligned_depth_to_color/image_raw
    camera_info_topic: /camera/camera/color/camera_info
    ground_truth_topic: /applefit/ground_truth
    publish_ground_truth: true
    qos_reliability: reliable        # reliable | best_effort
    qos_depth: 10
    wait_for_subscribers: 0          # wait for this many color subscribers before playing
    wait_timeout_s: 10.0
    start_delay_s: 0.0
    exit_when_done: true
    linger_s: 2.0                    # keep running this long after the last message (reliable resends)

/**/apple_estimator:
  ros__parameters:
    color_topic: /camera/camera/color/image_raw
    depth_topic: /camera/camera/aligned_depth_to_color/image_raw
    camera_info_topic: /camera/camera/color/camera_info
    ground_truth_topic: /applefit/ground_truth
    masks: model                     # model (detection pipeline) | gt (synthetic-bag ground truth: testing)
    config: ""                       # applefit parameter YAML (detect:, geometry:, tracker:); "" = defaults
    qos_reliability: reliable        # reliable | best_effort (receives from both kinds, may lose frames)
    qos_depth: 5
    sync_slop_s: 0.015               # largest color/depth stamp difference in a pair, s
    sync_queue_size: 10
    sync_max_jump_s: 1.0             # a stamp this far from its stream's newest breaks continuity, s
    sync_jump_confirm: 3             # that many such stamps in a row are a time jump (fewer: outliers, dropped)
    queue_size: 1                    # frames waiting for processing; beyond that the oldest is dropped
    prefer_fresh: true               # queue_size 1: a frame waiting over half the frame interval gives way to the next
    pipelined: false                 # true: detect the next frame while this one is measured (more results/s, each later)
    marker_lifetime_s: 0.5
    publish_debug_image: true        # only rendered while someone subscribes
    gt_wait_s: 5.0                   # masks:=gt: how long a frame waits for its ground truth
    stats_period_s: 5.0              # log line with the figures of /diagnostics
    diagnostics_period_s: 1.0        # /diagnostics (diagnostic_msgs/DiagnosticArray); 0 = not published
    diagnostics_window_s: 5.0        # the rates and the status level look at this many recent seconds

/**/apple_receiver:
  ros__parameters:
    apples_topic: apple_estimator/apples_json   # relative: follows the namespace the nodes run in
    csv_path: apple_data.csv
    qos_reliability: reliable
    max_frames: 0                    # stop after this many frames (0 = never)
    idle_exit_s: 0.0                 # stop this long after the last message (0 = never)
    latency_csv: ""                  # per-frame stamp/receipt/latency log ("" = off; used by applefit bench ros)
