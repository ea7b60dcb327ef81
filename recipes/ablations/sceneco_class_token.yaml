# SceneCo attends to the voxel ViT's class token only, not its patch tokens (Table 5). One token has no
# place, so its queries carry no position code either.
model:
  init_args:
    sceneco:
      scene_tokens: class
      query_position: none
trainer:
  default_root_dir: runs/ablations/sceneco_class_token
