# SceneCo trained without Stage 1 (the paper's "w/o inbetweening", Table 6): no CaKey adapter file.
#   sceneadapt fit -c recipes/demo/stage2_sceneco.yaml -c recipes/ablations/sceneco_single_stage.yaml
model:
  init_args:
    adapters: null
trainer:
  default_root_dir: runs/ablations/sceneco_single_stage
