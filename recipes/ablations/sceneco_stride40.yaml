# Stage 2 keyframe stride s_k = 40 (Table 4, Fig. "Effect of Keyframe Strides").
model:
  init_args:
    keyframe_stride: 40
trainer:
  default_root_dir: runs/ablations/sceneco_stride40
