# Stage 2 keyframe stride s_k = 80 (Table 4, Fig. "Effect of Keyframe Strides").
model:
  init_args:
    keyframe_stride: 80
trainer:
  default_root_dir: runs/ablations/sceneco_stride80
