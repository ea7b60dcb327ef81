"""The bad-input corpus: every subcommand fed what a new user might feed it.

Each case asserts the whole contract: exit code 2, exactly one line on stderr that names the file
or flag at fault, no traceback, nothing on stdout, and no new file anywhere under the workspace
(an output set is whole or absent). Cases run in-process through :func:`sceneadapt.commands.main`; a
few run as real processes, where Lightning's start-up lines would reach the terminal.
"""

from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from stage_fakes import FakeDataModule
from test_bvh import TINY as BVH_TINY

from sceneadapt.commands import main

# plain dicts: what a recipe's init_args hold, and what the stages take as well
TINY = {"text_encoder": "hash:16", "backbone": {"latent_dim": 32, "num_layers": 2, "num_heads": 2, "ff_size": 64},
        "diffusion": {"steps": 20}}
TINY_VIT = {"vit": {"width": 32, "depth": 1, "heads": 2}, "sceneco": {"heads": 2}}
PWNED = Path(__file__).with_name(".pwned-by-corpus")  # a refused pickle would create this file

HIERARCHY = BVH_TINY.split("MOTION")[0]  # two joints, nine channels


class EncodedFakes(FakeDataModule):
    """The in-memory batches, declaring the text encoder they were embedded with."""

    def __init__(self, text_encoder: str = "hash:16", n: int = 8, T: int = 16, batch_size: int = 4):
        super().__init__(n=n, T=T, batch_size=batch_size)
        self.save_hyperparameters()


class Hostile:
    """Pickles to a call of ``os.system``: loading it with plain pickle would run a command."""

    def __reduce__(self):
        return os.system, (f"touch {PWNED}",)


def _put(f: dict, key: str, path: Path) -> Path:
    f[key] = path
    return path


def _bvh(path: Path, frames: int = 2, frame_time: str = "0.05", rows: str | None = None) -> Path:
    rows = rows if rows is not None else "\n".join("0 90 0 0 0 0 0 0 0" for _ in range(frames))
    path.write_text(f"{HIERARCHY}MOTION\nFrames: {frames}\nFrame Time: {frame_time}\n{rows}\n")
    return path


@pytest.fixture(scope="module")
def ws(tmp_path_factory, tiny_world) -> dict[str, Path]:
    """The corpus's files: tiny models, hostile/torn/foreign files, meshes, motions, recipes, worlds."""
    import shutil

    from fixtures_trumans import SequenceSpec, write_trumans_fixture

    from sceneadapt.stages import SceneAware, TextToMotion

    root = tmp_path_factory.mktemp("corpus")
    f: dict[str, Path] = {"root": root}
    torch.manual_seed(0)
    m = TextToMotion(**TINY)
    f["s0"] = root / "stage0.ckpt"
    torch.save({"state_dict": m.state_dict(), "hyper_parameters": dict(m.hparams), "sceneadapt_class": "TextToMotion"},
               f["s0"])
    f["s2"] = SceneAware(base_ckpt=str(f["s0"]), adapters=None, **TINY_VIT).save_adapter_file(root / "stage2.safetensors")
    f["evil"] = root / "evil.ckpt"
    torch.save({"state_dict": {}, "hyper_parameters": {}, "payload": Hostile()}, f["evil"])
    f["evil_raw"] = root / "evil_raw.ckpt"
    f["evil_raw"].write_bytes(pickle.dumps(Hostile(), protocol=4))
    data = f["s0"].read_bytes()
    _put(f, "trunc", root / "truncated.ckpt").write_bytes(data[: len(data) // 2])
    with zipfile.ZipFile(f.setdefault("garbage", root / "garbage.ckpt"), "w") as z:
        z.writestr("archive/data.pkl", b"not a pickle")
    _put(f, "junk", root / "junk.ckpt").write_bytes(b"\x00" * 64)
    _put(f, "empty", root / "empty.ckpt").write_bytes(b"")
    _put(f, "folder", root / "a_folder.ckpt").mkdir()
    _put(f, "file", root / "plain.txt").write_text("a file, not a folder\n")
    _put(f, "bad_adapters", root / "junk.safetensors").write_bytes(b"\x01" * 32)
    # meshes: a box 1e6 m across (1e23 voxels at 2 cm), undecodable bytes, an unsupported suffix
    import trimesh

    trimesh.creation.box(extents=(1e6, 1e6, 1e6)).export(f.setdefault("huge_obj", root / "huge.obj"))
    _put(f, "garbage_obj", root / "garbage.obj").write_bytes(bytes(range(128, 256)) * 4)
    _put(f, "txt_scene", root / "scene.txt").write_text("v 0 0 0\n")
    joints = np.random.default_rng(0).normal(size=(30, 22, 3)).astype(np.float32)
    np.save(f.setdefault("joints", root / "clip_joints.npy"), joints)
    np.save(f.setdefault("bad_shape", root / "bad_shape.npy"), np.zeros((30, 21, 3), np.float32))
    nan = joints.copy()
    nan[3, 4, 1] = np.nan
    np.save(f.setdefault("nan_joints", root / "nan_joints.npy"), nan)
    np.save(f.setdefault("huge_joints", root / "huge_joints.npy"), joints * np.float32(1e30))
    np.save(f.setdefault("object_npy", root / "objects.npy"), np.array([{"a": 1}], dtype=object), allow_pickle=True)
    f["bvh_long"] = _bvh(root / "long.bvh", frame_time="1e9")
    f["bvh_inf"] = _bvh(root / "inf.bvh", frame_time="inf")
    f["bvh_nan"] = _bvh(root / "nan.bvh", frame_time="nan")
    f["bvh_short"] = _bvh(root / "short.bvh", frames=5, rows="0 90 0 0 0 0 0 0 0")
    f["bvh_ok"] = _bvh(root / "ok.bvh")
    _put(f, "bvh_text", root / "notes.bvh").write_text("just some notes\n")
    _put(f, "bvh_binary", root / "binary.bvh").write_bytes(bytes(range(256)))
    _put(f, "hml_blocked", root / "hml_blocked").mkdir()
    (f["hml_blocked"] / "new_joints").write_text("a file where the folder goes\n")
    # a CLIP folder whose weights file holds code
    _put(f, "clip", root / "clip_hostile").mkdir()
    (f["clip"] / "config.json").write_text(json.dumps({"model_type": "clip_text_model"}))
    torch.save({"weight": Hostile()}, f["clip"] / "pytorch_model.bin")
    # the released T2M evaluator layout with a pickle inside finest.tar
    t2m = root / "t2m_release"
    (t2m / "t2m" / "text_mot_match" / "model").mkdir(parents=True)
    torch.save({"movement_encoder": Hostile()}, t2m / "t2m" / "text_mot_match" / "model" / "finest.tar")
    np.save(t2m / "t2m_mean.npy", np.zeros(263, np.float32))
    np.save(t2m / "t2m_std.npy", np.ones(263, np.float32))
    (t2m / "glove").mkdir()
    np.save(t2m / "glove" / "our_vab_data.npy", np.zeros((4, 300), np.float32))
    (t2m / "glove" / "our_vab_idx.json").write_text(json.dumps({"unk": 0, "sos": 1, "eos": 2, "a": 3}))
    f["finest"] = t2m / "t2m" / "text_mot_match" / "model" / "finest.tar"
    for d in ("hml", "tru", "tru/Scene"):  # folders that pass the recipe's checks, so later faults show
        (root / d).mkdir()
    eval_recipe = {"data": {"humanml3d": str(root / "hml"), "trumans": str(root / "tru")},
                   "evalset": {"path": str(root / "evalset.json")}, "evaluator": {"kind": "t2m", "path": str(t2m)},
                   "stage0": str(f["s0"]), "out": str(root / "eval_out"),
                   "protocol": {"replications": 1, "num_samples": 32}}
    _put(f, "eval_t2m", root / "eval_t2m.yaml").write_text(yaml.safe_dump(eval_recipe))
    _put(f, "eval_unknown", root / "eval_unknown.yaml").write_text(yaml.safe_dump({**eval_recipe, "colour": "red"}))
    _put(f, "eval_outfile", root / "eval_outfile.yaml").write_text(yaml.safe_dump({**eval_recipe, "out": str(f["file"])}))
    _put(f, "eval_garbage", root / "eval_garbage.yaml").write_text("data: [unclosed\n  : : :\n")
    fit_recipe = {
        "seed_everything": 1,
        "model": {"class_path": "sceneadapt.stages.TextToMotion", "init_args": TINY},
        "data": {"class_path": "stage_fakes.FakeDataModule", "init_args": {"n": 8, "T": 16, "batch_size": 4}},
        "trainer": {"max_steps": 1, "limit_val_batches": 1, "enable_progress_bar": False,
                    "enable_model_summary": False, "accelerator": "cpu", "devices": 1},
    }
    _put(f, "fit", root / "fit.yaml").write_text(yaml.safe_dump(fit_recipe))
    clip_recipe = yaml.safe_load(yaml.safe_dump(fit_recipe))
    clip_recipe["model"]["init_args"]["text_encoder"] = f"clip:{f['clip']}"
    _put(f, "fit_clip", root / "fit_clip.yaml").write_text(yaml.safe_dump(clip_recipe))
    stage1 = {**yaml.safe_load(yaml.safe_dump(fit_recipe)),
              "model": {"class_path": "sceneadapt.stages.Inbetweening", "init_args": {"base_ckpt": str(f["s0"])}},
              "data": {"class_path": "test_bad_input_corpus.EncodedFakes", "init_args": {"text_encoder": "hash:32"}}}
    _put(f, "fit_stage1", root / "fit_stage1.yaml").write_text(yaml.safe_dump(stage1))
    # scenes: a TRUMANS sequence that walks off its Scene/ grid; a world without Scene/; a recipe of no rows
    leaves = [SequenceSpec("seq_out", "room_a", [(0.0, -2.0), (3.4, -2.0), (3.4, 1.0)], 420)]
    f["tru_out"] = write_trumans_fixture(root / "tru_out", sequences=leaves, bad_frames=None).root
    trumans_fit = {**yaml.safe_load(yaml.safe_dump(fit_recipe)),
                   "data": {"class_path": "sceneadapt.datamodules.TrumansDataModule",
                            "init_args": {"root": str(f["tru_out"]), "text_dim": 16}}}
    _put(f, "fit_trumans_out", root / "fit_trumans_out.yaml").write_text(yaml.safe_dump(trumans_fit))
    f["world_noscene"] = root / "world_noscene"
    shutil.copytree(tiny_world / "humanml3d", f["world_noscene"] / "humanml3d")
    shutil.copytree(tiny_world / "trumans", f["world_noscene"] / "trumans", ignore=shutil.ignore_patterns("Scene", ".*"))
    world_check = {"data": {"world": str(f["world_noscene"])}, "evalset": {"path": str(root / "es_world.json")},
                   "out": str(root / "world_out")}
    _put(f, "eval_noscene", root / "eval_noscene.yaml").write_text(yaml.safe_dump(world_check))
    _put(f, "eval_norows", root / "eval_norows.yaml").write_text(yaml.safe_dump({**world_check, "real_motion": False,
                                                                                "data": {"world": str(tiny_world)}}))
    stage2 = {**yaml.safe_load(yaml.safe_dump(fit_recipe)),
              "model": {"class_path": "sceneadapt.stages.SceneAware",
                        "init_args": {"base_ckpt": str(f["s0"]), **TINY_VIT, "grid_extent": "${data.init_args.grid_extent}"}},
              "data": {"class_path": "sceneadapt.datamodules.SceneAdaptDataModule",
                       "init_args": {"root": str(tiny_world), "text_encoder": "hash:16", "max_frames": 64, "clip_frames": 64,
                                     "grid_extent": [-4.4, 4.4, 0.0, 2.4, -4.0, 4.8]}}}
    _put(f, "fit_stage2", root / "fit_stage2.yaml").write_text(yaml.safe_dump(stage2))
    return f


@dataclass
class Case:
    name: str
    argv: Callable[[dict, Path], list[str]]  # (workspace, case folder) -> argv
    names: Callable[[dict, Path], str]  # the file or flag the line must contain
    also: str = ""  # another fragment the line must contain
    prepare: Callable[[dict, Path], None] | None = None


def G(*extra: str) -> Callable[[dict, Path], list[str]]:
    """``generate`` on the tiny Stage 0 model with ``extra`` (``{out}``, ``{s0}``... are filled in)."""
    def argv(f: dict, d: Path) -> list[str]:
        base = ["generate", "--ckpt", "{s0}", "--text", "a person walks", "--steps", "1", "--sampler", "ddim", "--video", "none",
                "--out", "{out}"]
        return [a.format(out=d / "out", **{k: str(v) for k, v in f.items()}) for a in base + list(extra)]
    return argv


def A(*args: str) -> Callable[[dict, Path], list[str]]:
    """Any subcommand: ``{out}`` is the case folder's ``out``, ``{key}`` a workspace file."""
    return lambda f, d: [a.format(out=d / "out", case=d, **{k: str(v) for k, v in f.items()}) for a in args]


def P(fmt: str) -> Callable[[dict, Path], str]:
    return lambda f, d: fmt.format(out=d / "out", case=d, **{k: str(v) for k, v in f.items()})


def _mkdir(rel: str) -> Callable[[dict, Path], None]:
    return lambda f, d: (d / "out" / rel).mkdir(parents=True)


def _write_file(rel: str) -> Callable[[dict, Path], None]:
    def prep(f: dict, d: Path) -> None:
        (d / rel).parent.mkdir(parents=True, exist_ok=True)
        (d / rel).write_text("x\n")
    return prep


PICKLE = "holds pickled code"
CASES = [
    # ---- generate: numbers, device, output folder
    Case("gen-seconds-nan", G("--seconds", "nan"), P("--seconds")),
    Case("gen-seconds-inf", G("--seconds", "inf"), P("--seconds")),
    Case("gen-seconds-negative", G("--seconds", "-2"), P("--seconds")),
    Case("gen-seconds-too-long", G("--seconds", "60"), P("--seconds")),
    Case("gen-out-is-a-file", G("--out", "{file}"), P("{file}")),
    Case("gen-out-under-a-file", G("--out", "{file}/out"), P("{file}")),
    Case("gen-out-read-only-fs", G("--out", "/sys/sceneadapt-out"), P("/sys/sceneadapt-out")),
    Case("gen-out-under-proc", G("--out", "/proc/sceneadapt-out"), P("/proc/sceneadapt-out")),
    Case("gen-device-bogus", G("--device", "bogus"), P("--device")),
    Case("gen-device-absent-cuda", G("--device", "cuda:7"), P("--device")),
    Case("gen-later-sample-is-a-folder", G("--num", "2"), P("{out}/sample01_joints.npy"),
         prepare=_mkdir("sample01_joints.npy")),
    Case("gen-samples-json-is-a-folder", G(), P("{out}/samples.json"), prepare=_mkdir("samples.json")),
    Case("gen-num-zero", G("--num", "0"), P("--num")),
    Case("gen-num-over-limit", G("--num", "100000"), P("--num"), also="SCENEADAPT_MAX_SAMPLES"),
    Case("gen-num-not-int", G("--num", "abc"), P("--num")),
    Case("gen-steps-zero", G("--steps", "0"), P("--steps")),
    Case("gen-wt-nan", G("--wt", "nan"), P("--wt")),
    Case("gen-ws-negative", G("--ws", "-1"), P("--ws")),
    Case("gen-start-negative-no-equals", G("--start", "-1,0"), P("--start"), also="three numbers"),
    Case("gen-start-not-numbers", G("--start", "a,b,c"), P("--start")),
    Case("gen-unknown-flag", G("--bogus", "1"), P("--bogus")),
    Case("gen-missing-out", A("generate", "--ckpt", "{s0}", "--text", "walk"), P("--out")),
    Case("gen-empty-text", G("--text", "   "), P("--text")),
    # ---- generate: checkpoints (pickles, torn and foreign files)
    Case("gen-ckpt-pickled-code", G("--ckpt", "{evil}"), P("{evil}"), also=PICKLE),
    Case("gen-ckpt-raw-pickle", G("--ckpt", "{evil_raw}"), P("{evil_raw}"), also=PICKLE),
    Case("gen-ckpt-truncated", G("--ckpt", "{trunc}"), P("{trunc}")),
    Case("gen-ckpt-garbage-zip", G("--ckpt", "{garbage}"), P("{garbage}")),
    Case("gen-ckpt-junk", G("--ckpt", "{junk}"), P("{junk}")),
    Case("gen-ckpt-empty", G("--ckpt", "{empty}"), P("{empty}")),
    Case("gen-ckpt-folder", G("--ckpt", "{folder}"), P("{folder}")),
    Case("gen-ckpt-missing", G("--ckpt", "{root}/nope.ckpt"), P("{root}/nope.ckpt")),
    Case("gen-adapters-junk", G("--adapters", "{bad_adapters}"), P("{bad_adapters}")),
    # ---- generate: scenes and keyframes
    Case("gen-mesh-1e6-m", G("--adapters", "{s2}", "--scene", "{huge_obj}"), P("{huge_obj}"),
         also="SCENEADAPT_MAX_GRID_CELLS"),
    Case("gen-garbage-obj", G("--adapters", "{s2}", "--scene", "{garbage_obj}"), P("{garbage_obj}")),
    Case("gen-scene-missing", G("--adapters", "{s2}", "--scene", "{root}/nope.obj"), P("{root}/nope.obj")),
    Case("gen-scene-unsupported", G("--adapters", "{s2}", "--scene", "{txt_scene}"), P("{txt_scene}")),
    Case("gen-scene-needs-stage2", G("--scene", "{huge_obj}"), P("{huge_obj}")),
    Case("gen-keyframes-bad-shape", G("--keyframes", "{bad_shape}"), P("{bad_shape}")),
    Case("gen-keyframes-nan", G("--keyframes", "{nan_joints}"), P("{nan_joints}")),
    Case("gen-keyframes-scaled-1e30", G("--keyframes", "{huge_joints}"), P("{huge_joints}"), also="m from the origin"),
    Case("gen-keyframes-pickled", G("--keyframes", "{object_npy}"), P("{object_npy}")),
    # ---- import-bvh (table rows 5-7)
    Case("bvh-frame-time-1e9", A("import-bvh", "{bvh_long}", "{out}"), P("{bvh_long}"),
         also="SCENEADAPT_MAX_BVH_SECONDS"),
    Case("bvh-frame-time-inf", A("import-bvh", "{bvh_inf}", "{out}"), P("{bvh_inf}")),
    Case("bvh-frame-time-nan", A("import-bvh", "{bvh_nan}", "{out}"), P("{bvh_nan}")),
    Case("bvh-fps-zero", A("import-bvh", "{bvh_ok}", "{out}", "--fps", "0"), P("--fps")),
    Case("bvh-fps-nan", A("import-bvh", "{bvh_ok}", "{out}", "--fps", "nan"), P("--fps")),
    Case("bvh-fps-negative", A("import-bvh", "{bvh_ok}", "{out}", "--fps", "-20"), P("--fps")),
    Case("bvh-new-joints-is-a-file", A("import-bvh", "{bvh_ok}", "{hml_blocked}"), P("{hml_blocked}/new_joints")),
    Case("bvh-out-is-a-file", A("import-bvh", "{bvh_ok}", "{file}"), P("{file}")),
    Case("bvh-missing", A("import-bvh", "{root}/nope.bvh", "{out}"), P("{root}/nope.bvh")),
    Case("bvh-not-bvh-text", A("import-bvh", "{bvh_text}", "{out}"), P("{bvh_text}")),
    Case("bvh-binary", A("import-bvh", "{bvh_binary}", "{out}"), P("{bvh_binary}")),
    Case("bvh-truncated-motion", A("import-bvh", "{bvh_short}", "{out}"), P("{bvh_short}")),
    Case("bvh-bad-name", A("import-bvh", "{bvh_ok}", "{out}", "--name", "../escape"), P("../escape")),
    # ---- export
    Case("export-missing-input", A("export", "{root}/nope.npy", "--to", "bvh"), P("{root}/nope.npy")),
    Case("export-unknown-format", A("export", "{joints}", "--to", "fbx"), P("--to")),
    Case("export-unsupported-input", A("export", "{file}", "--to", "bvh"), P("{file}")),
    Case("export-bad-shape", A("export", "{bad_shape}", "--to", "npy", "-o", "{out}.npy"), P("{bad_shape}")),
    Case("export-nan", A("export", "{nan_joints}", "--to", "bvh", "-o", "{out}.bvh"), P("{nan_joints}")),
    Case("export-pickled-npy", A("export", "{object_npy}", "--to", "bvh", "-o", "{out}.bvh"), P("{object_npy}")),
    Case("export-wrong-suffix", A("export", "{joints}", "--to", "bvh", "-o", "{out}.glb"), P("{out}.glb")),
    Case("export-out-is-a-folder", A("export", "{joints}", "--to", "npy", "-o", "{case}/taken.npy"),
         P("{case}/taken.npy"), prepare=lambda f, d: (d / "taken.npy").mkdir()),
    Case("export-out-under-a-file", A("export", "{joints}", "--to", "bvh", "-o", "{file}/x.bvh"), P("{file}")),
    Case("export-fps-zero", A("export", "{joints}", "--to", "bvh", "-o", "{out}.bvh", "--fps", "0"), P("fps")),
    Case("export-scene-missing", A("export", "{joints}", "--to", "glb", "-o", "{out}.glb", "--scene", "{root}/no.obj"),
         P("{root}/no.obj")),
    Case("export-bvh-frame-time-1e9", A("export", "{bvh_long}", "--to", "npy", "-o", "{out}.npy"), P("{bvh_long}")),
    # ---- view, evalset, synth
    Case("view-entries-not-int", A("view", "{root}", "--entries", "abc"), P("--entries")),
    Case("view-missing-folder", A("view", "{root}/nope"), P("{root}/nope")),
    Case("evalset-world-missing", A("evalset", "--world", "{root}/noworld", "--out", "{out}.json"),
         P("{root}/noworld")),
    Case("evalset-num-not-int", A("evalset", "--world", "{root}", "--out", "{out}.json", "--num", "x"), P("--num")),
    Case("synth-seed-negative", A("synth", "{out}", "--seed", "-1"), P("seed")),
    Case("synth-size-unknown", A("synth", "{out}", "--size", "galactic"), P("galactic")),
    # ---- evaluate (table row: a pickle inside finest.tar)
    Case("eval-finest-tar-pickle", A("evaluate", "-c", "{eval_t2m}", "--out", "{out}", "--quiet"), P("{finest}"),
         also=PICKLE + " (posix.system)"),
    Case("eval-recipe-missing", A("evaluate", "-c", "{root}/nope.yaml"), P("{root}/nope.yaml")),
    Case("eval-recipe-unknown-key", A("evaluate", "-c", "{eval_unknown}", "--out", "{out}"), P("{eval_unknown}")),
    Case("eval-recipe-garbage", A("evaluate", "-c", "{eval_garbage}", "--out", "{out}"), P("{eval_garbage}")),
    Case("eval-out-is-a-file", A("evaluate", "-c", "{eval_outfile}"), P("{file}")),
    Case("eval-device-bogus", A("evaluate", "-c", "{eval_t2m}", "--out", "{out}", "--device", "bogus"), P("--device")),
    Case("eval-replications-zero", A("evaluate", "-c", "{eval_t2m}", "--out", "{out}", "--replications", "0"),
         P("replications")),
    # ---- fit / validate / test (table rows 8-10 and the CLIP folder)
    Case("fit-max-steps-negative", A("fit", "-c", "{fit}", "--trainer.default_root_dir={out}",
                                     "--trainer.max_steps=-5"), P("trainer.max_steps")),
    Case("fit-lr-negative", A("fit", "-c", "{fit}", "--trainer.default_root_dir={out}",
                              "--model.init_args.optim.lr=-1"), P("model.init_args.optim.lr")),
    Case("fit-lr-nan", A("fit", "-c", "{fit}", "--trainer.default_root_dir={out}", "--model.init_args.optim.lr=nan"),
         P("lr"), also="nan"),
    Case("fit-batch-size-zero", A("fit", "-c", "{fit}", "--trainer.default_root_dir={out}",
                                  "--data.init_args.batch_size=0"), P("data.init_args.batch_size")),
    Case("fit-ckpt-pickled-code", A("fit", "-c", "{fit}", "--trainer.default_root_dir={out}", "--ckpt_path", "{evil}"),
         P("{evil}"), also=PICKLE),
    Case("fit-ckpt-garbage-zip", A("fit", "-c", "{fit}", "--trainer.default_root_dir={out}",
                                   "--ckpt_path", "{garbage}"), P("{garbage}")),
    Case("fit-ckpt-truncated", A("fit", "-c", "{fit}", "--trainer.default_root_dir={out}", "--ckpt_path", "{trunc}"),
         P("{trunc}")),
    Case("fit-ckpt-missing", A("fit", "-c", "{fit}", "--trainer.default_root_dir={out}",
                               "--ckpt_path", "{root}/nope.ckpt"), P("{root}/nope.ckpt")),
    Case("fit-root-dir-is-a-file", A("fit", "-c", "{fit}", "--trainer.default_root_dir={file}"), P("{file}")),
    Case("fit-clip-weights-hold-code", A("fit", "-c", "{fit_clip}", "--trainer.default_root_dir={out}"),
         P("{clip}/pytorch_model.bin"), also=PICKLE),
    Case("fit-stage1-text-encoder-differs", A("fit", "-c", "{fit_stage1}", "--trainer.default_root_dir={out}"),
         P("data.text_encoder"), also="hash:32"),
    Case("fit-unknown-key", A("fit", "-c", "{fit}", "--trainer.default_root_dir={out}", "--model.init_args.latnt=3"),
         P("latnt")),
    Case("validate-ckpt-pickled-code", A("validate", "-c", "{fit}", "--trainer.default_root_dir={out}",
                                         "--ckpt_path", "{evil_raw}"), P("{evil_raw}"), also=PICKLE),
    Case("validate-ckpt-junk", A("validate", "-c", "{fit}", "--trainer.default_root_dir={out}",
                                 "--ckpt_path", "{junk}"), P("{junk}")),
    Case("test-ckpt-empty", A("test", "-c", "{fit}", "--trainer.default_root_dir={out}", "--ckpt_path", "{empty}"),
         P("{empty}")),
    # ---- scenes: a trajectory its scene does not contain, empty grid extents, a world without
    # scenes, an evaluation recipe with no rows at all
    Case("fit-scene-misses-trajectory", A("fit", "-c", "{fit_trumans_out}", "--trainer.default_root_dir={out}"),
         P("{tru_out}/Scene/room_a.npy"), also="does not contain sequence 'seq_out'"),
    Case("fit-grid-extent-lo-equals-hi", A("fit", "-c", "{fit_stage2}", "--trainer.default_root_dir={out}",
                                           "--data.init_args.grid_extent=[1,1,0,2.4,-1,1]"), P("grid_extent"), also="lo < hi"),
    Case("fit-grid-extent-reversed", A("fit", "-c", "{fit_stage2}", "--trainer.default_root_dir={out}",
                                       "--data.init_args.grid_extent=[-1,1,2.4,0,-1,1]"), P("grid_extent"), also="on y"),
    Case("fit-grid-extent-five-numbers", A("fit", "-c", "{fit_stage2}", "--trainer.default_root_dir={out}",
                                           "--data.init_args.grid_extent=[-1,1,0,2.4,-1]"), P("grid_extent")),
    Case("eval-world-without-scenes", A("evaluate", "-c", "{eval_noscene}", "--out", "{out}"),
         P("{world_noscene}/trumans/Scene"), also="no scenes"),
    Case("eval-recipe-with-no-rows", A("evaluate", "-c", "{eval_norows}", "--out", "{out}"), P("{eval_norows}"),
         also="no rows at all"),
]


def _files(*roots: Path) -> set[str]:
    return {str(p) for r in roots for p in r.rglob("*")}


def _check_line(rc: int, out: str, err: str, names: str, also: str) -> None:
    lines = err.strip().splitlines()
    assert rc == 2, (rc, err[-2000:])
    assert "Traceback" not in err + out, err[-2000:]
    assert len(lines) == 1, err[-2000:]
    assert names in lines[0], (names, lines[0])
    assert also in lines[0], (also, lines[0])
    assert "weights_only" not in lines[0] and "weights-only" not in lines[0]
    assert out.strip() == "", out[-1000:]


def test_the_corpus_is_large_and_covers_every_subcommand():
    assert len(CASES) >= 60 and len({c.name for c in CASES}) == len(CASES)
    commands = {c.name.split("-")[0] for c in CASES}
    assert {"gen", "bvh", "export", "view", "evalset", "synth", "eval", "fit", "validate", "test"} <= commands


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_bad_input(case: Case, ws, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # anything written to "." would count as a new file
    if case.prepare is not None:
        case.prepare(ws, tmp_path)
    before = _files(ws["root"], tmp_path)
    capsys.readouterr()
    try:
        rc = main(case.argv(ws, tmp_path))
    except SystemExit as e:  # a subcommand must return 2, never exit with argparse's usage text
        rc = e.code if isinstance(e.code, int) else 1
    out, err = capsys.readouterr()
    _check_line(rc, out, err, case.names(ws, tmp_path), case.also)
    assert _files(ws["root"], tmp_path) == before, sorted(_files(ws["root"], tmp_path) - before)
    assert not PWNED.exists(), "a refused pickle ran code"


SUBPROCESS = ["fit-ckpt-pickled-code", "fit-max-steps-negative"]


@pytest.mark.parametrize("name", SUBPROCESS)
def test_bad_input_in_a_real_process(name: str, ws, tmp_path):
    """As a user sees it: Lightning's start-up lines (seed, accelerator, tips) never precede the error."""
    case = next(c for c in CASES if c.name == name)
    before = _files(ws["root"], tmp_path)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")]),
           "OMP_NUM_THREADS": "1"}
    res = subprocess.run([sys.executable, "-m", "sceneadapt", *case.argv(ws, tmp_path)], capture_output=True,
                         text=True, timeout=120, env=env, cwd=tmp_path, check=False)
    _check_line(res.returncode, res.stdout, res.stderr, case.names(ws, tmp_path), case.also)
    assert _files(ws["root"], tmp_path) == before
    assert not PWNED.exists()
