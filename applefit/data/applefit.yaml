# applefit default parameters: one section per concern; every key mirrors a field of that
# concern's frozen dataclass (unknown keys are errors). Copy and edit to override.

geometry:
  # applefit.geometry.GeometryConfig: estimate_apples (sphere fit, circle methods, cross-check)
  radius_min_m: 0.020          # radius prior of an apple, metres (no estimate but the thesis circle leaves it)
  radius_max_m: 0.060
  min_mask_px: 20              # smaller masks get status "tiny_mask"
  min_points: 30               # fewer valid depth points: "too_few_points" (no sphere fit)
  min_circle_points: 5
  min_valid_depth_share: 0.1   # less valid depth in the mask: only the thesis circle ("too_few_points")
  border_margin_px: 1          # masks this close to the image edge: "touches_border"
  edge_erode_px: 1             # erode the mask before back-projecting (flying pixels at the edge)
  depth_gate_sigma: 4.0        # keep |z - median| <= radius_max_m + depth_gate_sigma * sigma_z
  max_points: 256              # RANSAC on at most this many random points (finds the consensus)
  max_refine_points: 10000     # final least squares on at most this many
  ransac_max_trials: 1000
  ransac_batch: 32             # hypotheses scored together (one residual matrix)
  ransac_stop_probability: 0.999
  inlier_sigma: 3.0            # inlier threshold = max(inlier_min_m, inlier_sigma * sigma_z(range))
  inlier_min_m: 0.0015
  refine_iterations: 10
  residual: ray                # ray (along viewing rays; unbiased for stereo depth) or orthogonal
  statistical_outlier_removal: false  # open3d statistical outlier removal before the fit
  sor_neighbors: 16
  sor_std_ratio: 2.5
  sigma_disparity_px: 0.08     # D435 depth noise: sigma_z = z^2 sigma_d / (f B)
  baseline_m: 0.050
  depth_focal_px: 424.0
  noise_correlation_px: 50.0   # pixels per independent depth sample (for honest sigmas)
  mask_edge_sigma_px: 0.5      # 1-sigma error of the mask outline, pixels
  exact_mask_max_scatter_px: 0.35  # a mask declared exact whose colour edges scatter more than this about its outline (robust 1-sigma, px) is measured as approximate; 0 = off
  contradicted_mask_sigma_px: 3.0  # ... with this outline sigma, px (the bundled detector's)
  keypoint_sigma_r: 0.0        # 1-sigma keypoint error, share of the apple's image radius (0: exact; lifted onto the sphere by ray)
  stem_radius_share: 0.72      # stem keypoint's distance from the centre / radius (stem cavity; YCB 013 real-apple scan; 1.0 = sphere)
  refine_outline: true         # move the outline onto the colour edge; label occlusion boundaries by depth
  refine_search_px: 4.0        # how far along each outline normal the refinement looks, pixels
  grabcut_band_px: 0           # > 0: a detector's mask the refinement finds too wide is re-cut by GrabCut within this many pixels of its outline (3 measured); 0 = off
  outline_smooth_px: 13        # smooth a detector mask's outline over this many points (odd; its bumps are noise); 0 = off
  leak_cut: true               # outline a detector's mask without the part whose depth lies off the apple's sphere (a neighbour)
  silhouette_fit: enclosing    # the perspective-correct circle's cone: enclosing (the outline's extremes) or least_squares (every silhouette point; masks drawn generously by hand)
  detector_radius_quantile: 0.9  # a detector's mask: the circle's radius is this quantile of the silhouette points' distances from their least-squares axis (1 = the enclosing circle)
  circle_edge_px: 0.0          # widen the silhouette cone by this many pixels
  assume_stem_up: true         # no visible keypoints: caliper across image-up (apples hang stem-up)
  caliper_edge_px: 0.33        # widen the caliper half-width by this many pixels
  caliper_min_fill: 0.5        # masks filling less of their enclosing circle use the circle instead
  caliper_min_gain: 0.03       # ... and so do round silhouettes (caliper not 3 % narrower than the circle)
  caliper_max_gain: 0.15       # a caliper over 15 % narrower (more than an apple's shape allows): the sphere picks caliper or circle
  max_disagreement_sigma: 3.0  # sphere further than this from the silhouette: left out
  shape_sigma_silhouette: 0.035  # shape term of the expected radius error (fraction of R): silhouette
  shape_sigma_sphere: 0.09     # ... and sphere fit (measured with applefit bench accuracy)
  seed: 0

tracker:
  # applefit.track.TrackerConfig: apple IDs across frames and what counts as an apple (applefit run, the node)
  gate_m: 0.06                 # predicted 3D center within this distance of a detection may match
  gate_growth_m: 0.002         # ...widened by this much per frame the track went unmatched
  min_iou: 0.3                 # ...or a mask overlap (IoU) at least this large
  center_weight: 1.0           # cost = center_weight * distance / gate + mask_weight * (1 - IoU)
  mask_weight: 1.0
  max_missed: 5                # frames a track survives without a match (short occlusions keep the ID)
  max_missed_in_view: 30       # ...a counted apple whose predicted box is still inside the image (hidden by a leaf)
  min_hits: 3                  # frames an apple must be matched in to be counted
  min_evidence: 1.5            # and its evidence: sum of scores of detections whose sphere fit agrees with the
  inconsistent_penalty: 0.5    #   silhouette, less this times the score of the others (leaves track cleanly but are flat)
  border_weight: 0.5           # evidence of a mask cut by the image border counts this much (cut silhouette)
  merge_radius_factor: 1.0     # two detections of a frame with 3D centers closer than this x radius: one apple in pieces
  scene_motion: true           # predict tracks with the median velocity of all (apples hang still, the camera moves)
  velocity_alpha: 0.5          # smoothing of the per-track velocity (camera motion)
  low_conf: 0.1                # detections from this score up to detect.conf only extend tracks (second round), start none

detect:
  # applefit.detect.DetectConfig: YOLO segmentation + keypoints on onnxruntime (Pipeline)
  seg_model: ""                # ONNX file ("" = bundled applefit/models/apple_seg.onnx); relative to this file
  pose_model: ""               # ONNX file ("" = bundled applefit/models/apple_pose.onnx)
  keypoint_model: ""           # ONNX file ("" = bundled applefit/models/apple_keypoints.onnx, top-down on each apple)
  use_pose: true               # keypoints at all (stem axis); false = masks only
  keypoints: auto              # crop (keypoint model on each apple's crop), pose (pose model), or auto:
                               # pose when pose_model names a model of one's own, else crop
  keypoint_flip: false         # true: the keypoint model also reads each crop mirrored and averages the two (flip test; then keypoint_sigma_r 0.06)
  parallel_models: true        # pose model in a second thread while segmentation runs (false: one after the other)
  imgsz: 0                     # input size of dynamic-shape exports (0 = from the model: 576 for the bundled one); fixed exports ignore it
  letterbox: auto              # dynamic exports: auto = smallest stride-aligned rectangle (ultralytics predict), or square
  retina_masks: false          # masks resampled from the prototypes straight to image pixels (ultralytics retina_masks)
  mirrored: off                # segmentation on the mirror image too: union | mean | masks (docs/performance.md)
  channels: rgb                # channel order of the images: rgb (RealSense rgb8) or bgr (OpenCV)
  conf: 0.25                   # segmentation score threshold (ultralytics predict default)
  iou: 0.7                     # NMS IoU threshold (ultralytics default)
  pose_conf: 0.25              # pose score threshold
  max_det: 300                 # most detections per image after NMS (ultralytics default)
  kpt_conf: 0.5                # keypoints below this confidence (visibility probability) are reported as not visible
  match_min_iou: 0.3           # pose box must overlap the mask box at least this much to be matched
  match_near_px: 3             # a keypoint counts as on the mask within this many pixels
  threads: 0                   # onnxruntime threads per model (0 = all cores)
  mask_edge_sigma_px: 3.0      # outline error of model masks, px (replaces geometry.mask_edge_sigma_px for them)
  keypoint_sigma_r: 0.07       # keypoint error of the models, share of the apple's image radius (replaces geometry.keypoint_sigma_r; 0.06 with keypoint_flip)
  tiles: auto                  # large images: auto = also run on overlapping windows when the image side is over
                               # tile_max_scale x the model input (at 576 px never 640x480, 848x480, 1280x720), off, COLSxROWS
  tile_max_scale: 2.5          # auto: each window shrunk at most this many times to the model input
  tile_overlap: 0.2            # share of a window that neighbouring windows share
  verify: auto                 # apple verifier on each mask's crop, drops leaves and background: auto = on with the
                               # bundled segmentation model (trained on its mistakes), off with one's own; on, off
  verify_model: ""             # ONNX file ("" = bundled applefit/models/apple_verify.onnx)
  verify_min: 0.05             # detections the verifier gives a lower apple probability are dropped
  split_overlaps: true         # a pixel two kept masks claim goes to one of them, by depth, else colour (Pipeline)
  join_pieces: true            # detections on one fitted sphere (one apple cut by a leaf) measured as one (Pipeline)
