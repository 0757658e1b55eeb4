# Artifact detection (paper Sec. VII): ERFNet on ZED RGB + registered Boson IR, 3-D from stereo
# depth, keyframe-relative positions, clustering with confidence. These are the defaults.
# segmenter.checkpoint defaults to assets/models/artifact_segmenter.pt (shipped inside the package).
rate_hz: 5.0
segmenter:
  size: [336, 192]      # network input (W, H): half the ZED's 672x376
  threads: 1
  fallback_m: 5.0       # IR registration range where stereo has no depth
  runtime: torch        # or onnxruntime (the Jetson's path; pip install 'minequad[onnx]')
  # onnx: DIR           # onnxruntime: `minequad artifacts export-onnx --out DIR`'s files; unset: exported
                        # on first use into ~/.cache/minequad/onnx
localize:
  min_pixels: 6
  min_depth_pixels: 3
  min_depth_fraction: 0.2
  max_range_m: 15.0
  max_pose_age_s: 0.5
cluster:
  distance_m: 1.5
  window_s: 30.0
  min_detections: 1
# calibration defaults to assets/models/report_confidence.json (minequad artifacts calibrate)
thumbnail_px: 96        # longer side of the JPEG crop each report carries; 0: none
