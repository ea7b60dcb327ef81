# SceneCo and the voxel ViT in the paper's form: queries without a position code and the ViT's learned
# positional table, on the same fitted grid and data (docs/scene.md, "Where tokens and queries are").
model:
  init_args:
    sceneco:
      query_position: none
    vit:
      pos_encoding: learned
trainer:
  default_root_dir: runs/ablations/sceneco_paper_form
