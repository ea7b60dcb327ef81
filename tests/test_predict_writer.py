"""``sceneadapt predict`` writes its predictions (``results.npz``) instead of dropping them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml
from test_cli_stages import RECIPE

from sceneadapt.commands import main
from sceneadapt.export.bundle import read_bundle


def test_predict_writes_the_bundle(tiny_world: Path, tmp_path: Path, capsys):
    r = yaml.safe_load(yaml.safe_dump(RECIPE))
    r["data"]["init_args"]["root"] = str(tiny_world / "humanml3d")
    r["model"]["init_args"]["sampling"]["steps"] = 2
    recipe = tmp_path / "tiny.yaml"
    recipe.write_text(yaml.safe_dump(r))
    root = tmp_path / "run"
    assert main(["predict", "-c", str(recipe), f"--trainer.default_root_dir={root}",
                 "--trainer.limit_predict_batches=2"]) == 0
    assert "wrote 4 samples" in capsys.readouterr().out
    b = read_bundle(root / "predictions" / "results.npz")
    n = b["lengths"]
    assert b["joints"].shape[:2] == (4, n.max()) and b["features"].shape == (4, n.max(), 263)
    assert all(t.strip() for t in b["texts"]) and (b["seeds"] == -1).all()
    assert np.isfinite(b["joints"]).all() and not b["joints"][np.arange(n.max())[None] >= n[:, None]].any()
