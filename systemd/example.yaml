# An example parasightd configuration (install as /etc/parasight/<instance>.yaml).
source: v4l2:/dev/v4l/by-id/usb-046d_HD_Pro_Webcam_C920-video-index0?width=640&height=480&fps=30
listen:
  - unix:/run/parasight/webcam.sock
unix_mode: "0660"
clients:
  max_clients: 256          # connections beyond are closed at once (logged)
  handshake_timeout_s: 5    # a connection must send Hello within this (and before it, at most 64 KiB)
tracker:
  window: 13
  levels: 5
  min_features: 250
  max_features: 300
  align_to_reference: true   # correct each step against the feature's birth window (stops drift)
# Sessions (map.pb, points.ply, poses.tum, colmap/, session.json per block) go under this folder;
# the unit's StateDirectory is /var/lib/parasight/<instance>.
session_dir: /var/lib/parasight/webcam
# calibration: /etc/parasight/webcam-calibration.yaml   # OpenCV YAML; without it the focal length is estimated
# refine_calibration: false   # true: the map's refinements may move the calibration's focal length and lens
# scale_calibration: false   # true: a calibration of another size (same aspect ratio) is scaled to the source's
# start_session: false   # wait for `parasight session start` instead of starting on `source`
map:
  enabled: true
  window: 40     # keyframes per factorization block
  overlap: 10
  keyframe_interval: 0      # 0: keyframes by image motion and track survival; n: every n-th frame
  min_track_survival: 0.5   # a window closes early once half its first keyframe's tracks are gone
  bootstrap_window: 12      # the first block is tried after 12 keyframes (then every 4 more), not a full window
refinement:
  block_iterations: 30      # Ceres iterations per block
  local_blocks: 1           # newest blocks refined together after each paste
  local_iterations: 15
  final_iterations: 20      # whole-map refinement when the session stops
  release_focal_after_blocks: 4   # 0: the focal length is refined only at the end
