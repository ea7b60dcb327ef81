"""The adapter protocol, the registry of adapter kinds and the per-call :class:`AdapterContext`.

An adapter *kind* is a config dataclass plus a layer class (PEFT habit: config and layer apart, one
registration line per kind). :func:`~sceneadapt.adapters.inject.inject` builds one layer per
backbone block. A layer has one of two declared forms: the hook form (:class:`Adapter`) is called
from a forward hook at the spec's hook point and sees the hooked activation in batch-first form
``(B, S, d)`` together with the :class:`AdapterContext` of the call; the weight-swap form
(:class:`WeightSwapAdapter`) hooks its block's own modules once, when it is attached.

Third-party kinds register themselves through the entry-point group ``sceneadapt.adapters``: each
entry point names a zero-argument callable (or a module) that calls :func:`register_adapter`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any, Callable, ClassVar

import torch
from torch import Tensor, nn
from torch.utils.hooks import RemovableHandle

from sceneadapt.backbones.spec import BackboneSpec
from sceneadapt.config import Config
from sceneadapt.errors import InputError

ENTRY_POINT_GROUP = "sceneadapt.adapters"
STATIC_SLOTS_PER_KEY = 64  # condition sets kept per static value (the row chunks of one run: a few to tens)


@dataclass(frozen=True)
class AdapterConfig(Config):
    """Base of adapter config dataclasses: JSON round trip (what an adapter file stores, rebuilt by
    ``from_dict``) and validation in ``__post_init__``."""


@dataclass
class AdapterContext:
    """Per-call conditions the hooks read (docs/architecture.md, "How a denoiser call flows with adapters").

    Set it with ``handle.conditions(...)``; every tensor is batched like the backbone call it
    accompanies (a sampler that stacks 2B or 3B guidance terms into one call stacks these too).

    - ``t``          (B,) long diffusion timesteps
    - ``keyframes``  (B, T, F) keyframe motion in the backbone's normalised feature space (F = 263);
      values at non-keyframe positions are ignored
    - ``key_mask``   (B, T) bool, True = keyframe
    - ``pad_mask``   (B, T) bool, True = padded frame
    - ``scene``      (B, P, d_s) scene tokens, or the ``(patch_tokens, class_token)`` pair a
      :class:`~sceneadapt.scene.VoxelViT` returns, or None for the learnable null scene
    - ``has_scene``  (B,) bool; False rows use the null scene (text-motion prior batches, scene drop)
    - ``root_xz``    (B, T, 2) each motion frame's root (x, z) in metres in the canonical frame, read
      from the noisy sample x_t (SceneCo's ``query_position="root"``); set on the yielded context by the
      stage (:meth:`~sceneadapt.stages.adapted.AdaptedStage.adapted_call`), None when unused
    """

    t: Tensor | None = None
    keyframes: Tensor | None = None
    key_mask: Tensor | None = None
    pad_mask: Tensor | None = None
    scene: Tensor | tuple[Tensor, Tensor] | None = None
    has_scene: Tensor | None = None
    root_xz: Tensor | None = None
    _cache: dict[str, Any] = field(default_factory=dict, init=False, repr=False, compare=False)
    _static: dict[Any, Any] | None = field(default=None, init=False, repr=False, compare=False)
    _static_timesteps: Tensor | None = field(default=None, init=False, repr=False, compare=False)

    def cached(self, key: str, compute: Callable[[], Any]) -> Any:
        """A value derived from the conditions, computed once per backbone call and shared by every
        block (e.g. the keyframe indices). The handle empties the cache when a call begins, so
        condition tensors changed in place between calls are seen afresh."""
        if key not in self._cache:
            self._cache[key] = compute()
        return self._cache[key]

    @property
    def static_active(self) -> bool:
        """True inside ``handle.static_cache()`` with autograd off: :meth:`static` then reuses values."""
        return self._static is not None and not torch.is_grad_enabled()

    def static(self, key: str, sources: tuple[Tensor | None, ...], compute: Callable[[], Any]) -> Any:
        """A value that depends only on ``sources`` (condition tensors and the adapter's own
        parameters), computed once per ``handle.static_cache()`` scope and reused by later backbone
        calls, e.g. SceneCo's scene keys/values at every sampling step.

        A stored value is reused only while every source is the *same object* at the same version
        counter (in-place writes bump it; inference tensors have none, and cannot be written in place
        outside inference mode); anything else recomputes. Values are stored per ``key`` *and* per
        source identity, so calls on different condition tensors (e.g. a stacked batch evaluated in
        row chunks, one condition slice per chunk) each keep their own. Outside a scope, or with
        autograd on (training), it is just ``compute()``."""
        if not self.static_active:
            return compute()
        tag = tuple(_version(t) for t in sources)
        slots = self._static.setdefault(key, {})
        ids = tuple(id(t) for t in sources)
        hit = slots.get(ids)
        if hit is not None and all(a is b for a, b in zip(hit[0], sources)) and hit[1] == tag:
            return hit[2]
        value = compute()
        slots.pop(ids, None)
        slots[ids] = (sources, tag, value)  # holding the sources keeps their ids from being reused
        if len(slots) > STATIC_SLOTS_PER_KEY:  # a caller with fresh tensors every call: bounded memory
            del slots[next(iter(slots))]
        return value

    @property
    def run_timesteps(self) -> Tensor | None:
        """``(S,)`` the timesteps the current sampling run will call the denoiser with, when the
        sampler declared them (``handle.static_cache(timesteps=...)``) and the cache is active: a
        value that depends on ``t`` alone can then be tabulated for the whole run at its first call."""
        return self._static_timesteps if self.static_active else None

    @property
    def batch_size(self) -> int | None:
        for v in (self.t, self.keyframes, self.key_mask, self.pad_mask):
            if v is not None:
                return int(v.shape[0])
        return None

    def validate(self) -> None:
        """Check shapes, dtypes and finiteness once per call (not once per block)."""
        B = self.batch_size
        T = None
        if self.keyframes is not None:
            k = self.keyframes
            if k.ndim != 3:
                raise InputError("keyframes", f"expected (B, T, F), got shape {tuple(k.shape)}")
            if not k.is_floating_point():
                raise InputError("keyframes", f"expected a float tensor, got {k.dtype}")
            T = k.shape[1]
            if not torch.isfinite(k).all():
                bad = int((~torch.isfinite(k)).sum())
                raise InputError("keyframes", f"contains {bad} NaN/inf values")
        for name in ("key_mask", "pad_mask"):
            m = getattr(self, name)
            if m is None:
                continue
            if m.dtype != torch.bool or m.ndim != 2:
                raise InputError(name, f"expected a (B, T) bool tensor, got {m.dtype} of shape {tuple(m.shape)}")
            if m.shape[0] != B:
                raise InputError(name, f"batch size {m.shape[0]} does not match the other conditions' {B}")
            if T is not None and m.shape[1] != T:
                raise InputError(name, f"has {m.shape[1]} frames but keyframes has {T}")
            T = m.shape[1] if T is None else T
        if self.t is not None:
            if self.t.ndim != 1 or self.t.shape[0] != B or self.t.is_floating_point():
                raise InputError("t", f"expected (B,) integer timesteps with B={B}, got {self.t.dtype} {tuple(self.t.shape)}")
        if self.has_scene is not None:
            hs = self.has_scene
            if hs.dtype != torch.bool or hs.ndim != 1 or (B is not None and hs.shape[0] != B):
                raise InputError("has_scene", f"expected a (B,) bool tensor with B={B}, got {hs.dtype} {tuple(hs.shape)}")
        scenes = self.scene if isinstance(self.scene, tuple) else (self.scene,)
        for s in scenes:
            if s is None:
                continue
            if B is not None and s.shape[0] != B:
                raise InputError("scene", f"batch size {s.shape[0]} does not match the other conditions' {B}")
            if not torch.isfinite(s).all():
                raise InputError("scene", "scene tokens contain NaN/inf values")


def _version(t: Tensor | None) -> int | None:
    if t is None:
        return None
    try:
        return t._version
    except RuntimeError:  # an inference tensor: no version counter
        return -1


@dataclass(frozen=True)
class TokenLayout:
    """What a hook knows about the activation it modifies: prefix tokens, then motion frames."""

    prefix_tokens: int
    num_motion: int
    block_index: int


class Adapter(nn.Module):
    """One adapter layer for one backbone block, in one of the two declared forms:

    - the **hook form** (this class; CaKey, SceneCo): :meth:`forward` ``(h (B, S, d), ctx, layout) ->
      (B, S, d)`` runs inside the dispatch hook at the spec's hook point; ``h`` is the hooked activation
      in batch-first form (a transposed view for sequence-first backbones), with ``layout.prefix_tokens``
      condition tokens before ``layout.num_motion`` motion frames;
    - the **weight-swap form** (:class:`WeightSwapAdapter`; LoRA): the layer hooks its block's own
      modules once, in :meth:`WeightSwapAdapter.attach`, and is never dispatched.

    :func:`register_adapter` refuses a layer class that implements neither.
    """

    kind: ClassVar[str] = ""

    def __init__(self, config: Any, spec: BackboneSpec, block_index: int):
        super().__init__()
        self.config = config
        self.block_index = block_index

    def forward(self, h: Tensor, ctx: AdapterContext, layout: TokenLayout) -> Tensor:  # pragma: no cover
        raise NotImplementedError


class WeightSwapAdapter(Adapter):
    """The weight-swap form: :meth:`attach` creates the layer's parameters for ``block``'s target modules
    and hooks those modules (adding to their outputs, or substituting effective weights for one call),
    gated by ``enabled()``; it returns the hooks, which the handle removes with the rest. A layer that
    reads the call's conditions (ControlNet's scene) sets ``reads_context``; ``attach`` then also gets
    ``context``, a callable returning the current :class:`AdapterContext` (None outside ``handle.conditions``)."""

    reads_context: ClassVar[bool] = False

    def attach(self, block: nn.Module, block_name: str, enabled: Callable[[], bool]) -> list[RemovableHandle]:
        raise NotImplementedError

    def forward(self, *args: Any, **kwargs: Any) -> None:  # never dispatched: its hooks are its forward
        raise RuntimeError(f"{type(self).__name__} acts through the hooks attach() installs; it has no forward")


@dataclass(frozen=True)
class AdapterKind:
    name: str
    config_cls: type
    layer_cls: type[Adapter]


_REGISTRY: dict[str, AdapterKind] = {}
_entry_points_loaded = False


def register_adapter(name: str, config_cls: type, layer_cls: type[Adapter]) -> None:
    """Register an adapter kind under ``name`` (also its prefix in adapter files); refuses duplicates,
    and, here rather than at the first save or load, a config class an adapter file cannot store and
    rebuild (:func:`check_config_class`) or a layer class of neither declared form."""
    if not name.isidentifier():
        raise ValueError(f"adapter kind name must be an identifier, got {name!r}")
    if name in _REGISTRY:
        old = _REGISTRY[name]
        if old.config_cls is config_cls and old.layer_cls is layer_cls:
            return  # the same registration again (module re-import): harmless
        raise ValueError(f"adapter kind {name!r} is already registered ({old.layer_cls.__qualname__})")
    check_config_class(config_cls, name)
    if not (isinstance(layer_cls, type) and issubclass(layer_cls, Adapter)):
        raise TypeError(f"adapter {name!r}: the layer {layer_cls!r} must subclass sceneadapt.adapters.Adapter")
    if issubclass(layer_cls, WeightSwapAdapter):
        if layer_cls.attach is WeightSwapAdapter.attach:
            raise TypeError(f"adapter {name!r}: {layer_cls.__qualname__} is a WeightSwapAdapter without attach()")
    elif layer_cls.forward is Adapter.forward:
        raise TypeError(f"adapter {name!r}: {layer_cls.__qualname__} implements neither forward(h, ctx, layout) "
                        "(the hook form) nor, as a WeightSwapAdapter, attach(block, name, enabled)")
    _REGISTRY[name] = AdapterKind(name, config_cls, layer_cls)


def check_config_class(config_cls: Any, name: str) -> None:
    """What an adapter file needs of a config class: a dataclass deriving from :class:`AdapterConfig`
    (``to_dict()`` is what the file stores, ``from_dict()`` rebuilds it; frozen, as Python requires of a
    frozen base's subclasses) whose default instance round-trips through JSON; anything else raises
    ``TypeError`` naming the kind."""
    import json

    where = f"adapter {name!r}: config class {getattr(config_cls, '__qualname__', config_cls)!r}"
    if not (isinstance(config_cls, type) and dataclasses.is_dataclass(config_cls)):
        raise TypeError(f"{where} must be a dataclass")
    if not issubclass(config_cls, AdapterConfig):
        raise TypeError(f"{where} must subclass sceneadapt.adapters.AdapterConfig (to_dict/from_dict: what adapter "
                        "files store and rebuild)")
    try:
        default = config_cls()
    except TypeError:
        return  # no default instance (required fields): nothing more to check here
    try:
        again = config_cls.from_dict(json.loads(json.dumps(default.to_dict())))
    except (TypeError, ValueError) as e:
        raise TypeError(f"{where}: its default does not survive an adapter file's JSON ({e})") from None
    if again != default:
        raise TypeError(f"{where}: its default does not survive an adapter file's JSON ({default} -> {again})")


def unregister_adapter(name: str) -> None:
    """Remove a kind (tests and plugins that register temporary kinds)."""
    _REGISTRY.pop(name, None)


def _load_entry_points() -> None:
    global _entry_points_loaded
    if _entry_points_loaded:
        return
    _entry_points_loaded = True
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        obj = ep.load()
        if callable(obj):
            obj()


def registered_kinds() -> list[str]:
    _load_entry_points()
    return sorted(_REGISTRY)


def get_adapter_kind(name: str, where: str | None = None) -> AdapterKind:
    """Look a kind up (built-ins, then entry points); unknown names raise :class:`InputError`."""
    if name not in _REGISTRY:
        _load_entry_points()
    if name not in _REGISTRY:
        raise InputError(where, f"unknown adapter kind {name!r} (registered: {', '.join(sorted(_REGISTRY)) or 'none'})")
    return _REGISTRY[name]
