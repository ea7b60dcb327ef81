# Stage 2 keyframe stride s_k = 60 (Table 4, Fig. "Effect of Keyframe Strides").
model:
  init_args:
    keyframe_stride: 60
trainer:
  default_root_dir: runs/ablations/sceneco_stride60
