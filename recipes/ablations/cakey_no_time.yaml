# CaKey ablation: w/o time embedding (Supp. Table 7 row 3). An overlay composed after a Stage 1 recipe:
#   sceneadapt fit -c recipes/demo/stage1_cakey.yaml -c recipes/ablations/cakey_no_time.yaml
model:
  init_args:
    cakey:
      time_embedding: false
trainer:
  default_root_dir: runs/ablations/cakey_no_time
