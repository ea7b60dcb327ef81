# `sceneadapt evaluate -c recipes/eval/demo_val.yaml`: the demo's scene rows and probes on the val split
# (val captions, start poses in the val rooms): where the demo's Stage 2 choices are made, never on test.
# Rows: Stage 0, SceneAdapt at w_s 0 / 0.5 / 1 / 2 with its no-text rows, the paper-form SceneCo ablation
# (recipes/ablations/sceneco_paper_form.yaml) when trained; no inbetweening tables.
data:
  world: data/world
evalset:
  path: runs/demo/val/evalset.json
  num: 256
  seed: 0
  split: val
evaluator: runs/demo/evaluator/checkpoints/last.ckpt
stage0: runs/demo/stage0/checkpoints/last.ckpt
sampling:
  sampler: dpm++2m
  steps: 10
  spacing: karras
  w_t: 2.5
  guidance_interval: [0.0, 100.0]
  keyframe_warp: root
  batch_size: 64
  precision: auto
w_s: [0.0, 0.5, 1.0, 2.0]
protocol:
  replications: 4
  num_samples: 32
  seed: 0
  diversity_pairs: 300
scene:
  sceneadapt: runs/demo/stage2_sceneco/checkpoints/adapters-last.safetensors
  scene_term: true
  extra:
    - name: SceneCo, the paper's form (no query positions, learned patch table)
      adapters: runs/ablations/sceneco_paper_form/checkpoints/adapters-last.safetensors
      w_s: [0.0, 1.0, 2.0]
      optional: true
inbetween:
  imputation: false
  lora: null
  cakey: null
scene_inbetween:
  enabled: false
probes:
  enabled: true
  num: 32
  w_s: 1.0
out: runs/demo/val/report
