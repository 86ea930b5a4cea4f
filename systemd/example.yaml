# An example parasightd configuration (install as /etc/parasight/<instance>.yaml).
source: v4l2:/dev/v4l/by-id/usb-046d_HD_Pro_Webcam_C920-video-index0?width=640&height=480&fps=30
listen:
  - unix:/run/parasight/webcam.sock
unix_mode: "0660"
tracker:
  window: 13
  levels: 5
  min_features: 250
  max_features: 300
# Sessions (map.pb, points.ply, poses.tum, colmap/, session.json per block) go under this folder;
# the unit's StateDirectory is /var/lib/parasight/<instance>.
session_dir: /var/lib/parasight/webcam
# calibration: /etc/parasight/webcam-calibration.yaml   # OpenCV YAML; without it the focal length is estimated
map:
  enabled: true
  window: 40     # keyframes per factorization block (every 2nd frame is a keyframe)
  overlap: 10
