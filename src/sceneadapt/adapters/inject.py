"""``inject``: attach adapters to a backbone by forward hooks, and the :class:`AdapterHandle` that
owns them (design principle 2: adapters never edit a backbone).

Mechanism, in full:

- ``spec.blocks`` is matched (``fnmatch``, same depth as the pattern, so ``layers.*`` matches
  ``layers.3`` but not ``layers.3.self_attn``) against ``model.named_modules()``; the blocks are
  taken in module order. A pattern matching nothing, or fewer/more blocks than ``spec.num_blocks``,
  raises :class:`InputError` listing the names it saw (no silent partial matching).
- In each block, one *dispatch* forward hook sits on ``spec.hook``; it takes the hooked output
  (element 0 when the module returns a tuple, as ``nn.MultiheadAttention`` does), views it batch-first
  ``(B, S, d)`` and runs that block's adapter layers in registration order (CaKey, then SceneCo).
- PyTorch's fused ``TransformerEncoder``/``TransformerEncoderLayer`` fast path (eval + no_grad or
  inference_mode) skips submodules, so hooks would not fire, and it packs padded batches into
  NestedTensors. While the adapters are enabled, a forward pre-hook on the model, on every ancestor
  of the blocks and on every block switches ``torch.backends.mha`` fast path off for the duration of
  the call (the documented switch), and an ``always_call`` forward hook puts the previous value
  back, even when the forward raises. Outside adapter calls, and after :meth:`AdapterHandle.remove`,
  nothing of the backbone's behaviour differs. The switch is process-wide while a call runs: another
  thread's forward at that moment takes PyTorch's (numerically equivalent) slow path too.
- Adapter parameters live in the handle (an ``nn.Module``), never in the backbone, so the backbone's
  ``state_dict`` is untouched and ``remove()`` restores it, and its outputs, bitwise.
"""

from __future__ import annotations

import contextlib
import fnmatch
import weakref
from typing import Any, Callable, Iterator, Mapping

import torch
from torch import Tensor, nn
from torch.utils.hooks import RemovableHandle

from sceneadapt.adapters.base import AdapterContext, TokenLayout, WeightSwapAdapter, get_adapter_kind
from sceneadapt.backbones.spec import BackboneSpec
from sceneadapt.errors import InputError

# model -> its live handle; a second inject on the same model would run two dispatch chains with
# two contexts, so it is refused in favour of handle.add(...)
_LIVE: "weakref.WeakKeyDictionary[nn.Module, AdapterHandle]" = weakref.WeakKeyDictionary()


def _list_names(names: list[str], limit: int = 40) -> str:
    shown = ", ".join(repr(n) for n in names[:limit])
    return shown + (f", ... ({len(names) - limit} more)" if len(names) > limit else "")


def match_blocks(model: nn.Module, spec: BackboneSpec) -> list[tuple[str, nn.Module]]:
    """The blocks ``spec.blocks`` names, in module order; strict (see module docstring)."""
    depth = spec.blocks.count(".")
    named = [(n, m) for n, m in model.named_modules() if n]
    found = [(n, m) for n, m in named if n.count(".") == depth and fnmatch.fnmatchcase(n, spec.blocks)]
    if not found:
        near = [n for n, _ in named if n.count(".") <= depth]
        raise InputError(
            "BackboneSpec.blocks",
            f"{spec.blocks!r} matches no module of {type(model).__name__}; modules seen: {_list_names(near)}",
        )
    if spec.num_blocks is not None and len(found) != spec.num_blocks:
        raise InputError(
            "BackboneSpec.blocks",
            f"{spec.blocks!r} matches {len(found)} blocks of {type(model).__name__}, spec expects "
            f"{spec.num_blocks}: {_list_names([n for n, _ in found])}",
        )
    return found


def _hook_module(block_name: str, block: nn.Module, spec: BackboneSpec) -> nn.Module:
    try:
        mod = block.get_submodule(spec.hook)
    except AttributeError:
        subs = [n for n, _ in block.named_modules() if n]
        raise InputError(
            "BackboneSpec.hook", f"block {block_name!r} has no submodule {spec.hook!r}; its submodules: {_list_names(subs)}"
        ) from None
    width, where = _output_width(mod)
    if width is not None and width != spec.width:
        raise InputError("BackboneSpec.width", f"spec says width {spec.width}, but {block_name}.{spec.hook} has {where} {width}")
    if isinstance(mod, nn.MultiheadAttention) and mod.batch_first != (spec.layout == "batch_first"):
        # the attention output is in the attention's own layout: the wrong one would mix batch and time
        raise InputError("BackboneSpec.layout", f"spec says {spec.layout!r}, but {block_name}.{spec.hook} runs "
                                                f"batch_first={mod.batch_first}")
    return mod


def _output_width(mod: nn.Module) -> tuple[int | None, str]:
    """The width of what a hook point outputs, where its modules tell: an attention's ``embed_dim``, a
    LayerNorm's or Linear's own width, else its last Linear's ``out_features`` (the output projection of a
    hand-written attention); ``(None, "")`` when nothing in it says."""
    if isinstance(mod, nn.MultiheadAttention) or isinstance(getattr(mod, "embed_dim", None), int):
        return int(mod.embed_dim), "embed_dim"
    if isinstance(mod, nn.LayerNorm) and mod.normalized_shape:
        return int(mod.normalized_shape[-1]), "normalized_shape"
    linears = [(n, m) for n, m in mod.named_modules() if isinstance(m, nn.Linear)]
    if linears:
        name, last = linears[-1]
        return int(last.out_features), f"{name + '.' if name else ''}out_features"
    return None, ""


def _model_dtype_device(model: nn.Module) -> tuple[torch.dtype, torch.device]:
    for p in model.parameters():
        if p.is_floating_point():
            return p.dtype, p.device
    return torch.get_default_dtype(), torch.device("cpu")


class AdapterHandle(nn.Module):
    """The adapters attached to one backbone, and the switches that control them.

    ``handle.layers[kind][i]`` is the layer of kind ``kind`` in block ``i``; ``handle.extras`` holds
    modules saved with the adapters (the Stage 2 scene encoder). As an ``nn.Module`` it can be a child
    of a LightningModule, so its parameters are optimised and checkpointed with it.
    """

    def __init__(self, model: nn.Module, spec: BackboneSpec):
        super().__init__()
        self.spec = spec
        self.layers = nn.ModuleDict()
        self.extras = nn.ModuleDict()
        self.configs: dict[str, Any] = {}
        self._target = (model,)  # a tuple, so nn.Module does not adopt the backbone as a child
        blocks = match_blocks(model, spec)
        self.block_names = [n for n, _ in blocks]
        self._blocks = [b for _, b in blocks]
        self._hook_points = [_hook_module(n, b, spec) for n, b in blocks]
        self._ctx: AdapterContext | None = None
        self._static_store: dict[Any, Any] | None = None  # set by static_cache()
        self._static_timesteps: Tensor | None = None
        self._enabled = True
        self._off: set[str] = set()  # kinds skipped by disabled(*kinds)
        self._removed = False
        self._fastpath_saved: list[bool] = []
        self._hooks: list[RemovableHandle] = []
        self._dispatch_installed = False
        self._install_fastpath_guard(model)

    # ----------------------------------------------------------------------------------- set-up
    @property
    def model(self) -> nn.Module:
        return self._target[0]

    @property
    def num_blocks(self) -> int:
        return len(self._blocks)

    @property
    def kinds(self) -> list[str]:
        return list(self.layers.keys())

    def _install_fastpath_guard(self, model: nn.Module) -> None:
        guarded: dict[int, nn.Module] = {id(model): model}
        for name, block in zip(self.block_names, self._blocks):
            parts = name.split(".")
            for k in range(1, len(parts)):
                anc = model.get_submodule(".".join(parts[:k]))
                guarded[id(anc)] = anc
            guarded[id(block)] = block
        for mod in guarded.values():  # restored first among the forward hooks: the last to turn it off, the first back
            self._hooks.append(mod.register_forward_pre_hook(self._fastpath_off))
            self._hooks.append(mod.register_forward_hook(self._fastpath_restore, always_call=True, prepend=True))

    def _fastpath_off(self, module: nn.Module, args: Any) -> None:
        if not self._fastpath_saved and self._ctx is not None:
            self._ctx._cache.clear()  # the outermost guarded module: a new backbone call begins
        self._fastpath_saved.append(torch.backends.mha.get_fastpath_enabled())
        if self._enabled and len(self.layers):
            torch.backends.mha.set_fastpath_enabled(False)

    def _fastpath_restore(self, module: nn.Module, args: Any, output: Any) -> None:
        if self._fastpath_saved:
            torch.backends.mha.set_fastpath_enabled(self._fastpath_saved.pop())

    def add(self, kind: str, config: Any) -> None:
        """Build one ``kind`` layer per block and attach it after the kinds already present."""
        self._check_alive()
        if kind in self.layers:
            raise ValueError(f"adapter kind {kind!r} is already attached to this backbone")
        entry = get_adapter_kind(kind)
        if not isinstance(config, entry.config_cls):
            raise TypeError(f"adapter {kind!r} needs a {entry.config_cls.__name__}, got {type(config).__name__}")
        dtype, device = _model_dtype_device(self.model)
        layers = nn.ModuleList(entry.layer_cls(config, self.spec, i) for i in range(self.num_blocks)).to(device=device, dtype=dtype)
        self.layers[kind] = layers
        self.configs[kind] = config
        swaps = issubclass(entry.layer_cls, WeightSwapAdapter)  # the two forms of adapters/base.py
        if swaps:  # hooks on the block's own modules (LoRA on the attention projections)
            on = lambda k=kind: self._enabled and k not in self._off  # noqa: E731
            ctx = {"context": lambda: self._ctx} if entry.layer_cls.reads_context else {}  # ControlNet's scene
            for i, layer in enumerate(layers):
                self._hooks.extend(layer.attach(self._blocks[i], self.block_names[i], on, **ctx))
        elif not self._dispatch_installed:
            for i, mod in enumerate(self._hook_points):
                self._hooks.append(mod.register_forward_hook(self._make_dispatch(i)))
            self._dispatch_installed = True

    def attach_extra(self, name: str, module: nn.Module) -> None:
        """Keep ``module`` (e.g. the scene encoder) with the adapters: trained, saved and loaded with them."""
        if not name.isidentifier() or name in self.layers:
            raise ValueError(f"extra module name {name!r} must be an identifier distinct from the adapter kinds")
        self.extras[name] = module

    # ----------------------------------------------------------------------------------- hooks
    def _make_dispatch(self, i: int) -> Callable:
        spec = self.spec
        seq_first = spec.layout == "seq_first"

        def dispatch(module: nn.Module, args: Any, output: Any) -> Any:
            kinds = [k for k in self.layers if k not in self._off and not isinstance(self.layers[k][i], WeightSwapAdapter)]
            if not self._enabled or not kinds:
                return None
            ctx = self._ctx
            if ctx is None:
                raise RuntimeError(
                    f"adapters {kinds} fired in {self.block_names[i]} outside `handle.conditions(...)`; "
                    "wrap the backbone call in it (or in `handle.disabled()`)"
                )
            a = output[0] if isinstance(output, tuple) else output
            if a.is_nested:  # the guard above makes this unreachable; fail loudly if PyTorch changes
                raise RuntimeError(f"{self.block_names[i]}.{spec.hook} produced a NestedTensor")
            h = a.transpose(0, 1) if seq_first else a
            B, S, d = h.shape
            if d != spec.width:
                raise InputError("BackboneSpec.width", f"spec says width {spec.width}, the hooked activation has {d}")
            T = S - spec.prefix_tokens
            cb = ctx.batch_size
            if cb is not None and cb != B:
                raise InputError("conditions", f"batch size {cb} does not match the backbone call's batch {B}")
            for name in ("key_mask", "keyframes", "pad_mask"):
                v = getattr(ctx, name)
                if v is not None and v.shape[1] != T:
                    raise InputError(name, f"has {v.shape[1]} frames, the backbone runs {T} motion frames")
            layout = TokenLayout(spec.prefix_tokens, T, i)
            for k in kinds:
                h = self.layers[k][i](h, ctx, layout)
            out = h.transpose(0, 1) if seq_first else h
            return (out, *output[1:]) if isinstance(output, tuple) else out

        return dispatch

    # ----------------------------------------------------------------------------------- control
    def _check_alive(self) -> None:
        if self._removed:
            raise RuntimeError("this AdapterHandle was removed; inject again")

    @contextlib.contextmanager
    def conditions(
        self,
        *,
        t: Tensor | None = None,
        keyframes: Tensor | None = None,
        key_mask: Tensor | None = None,
        pad_mask: Tensor | None = None,
        scene: Tensor | tuple[Tensor, Tensor] | None = None,
        has_scene: Tensor | None = None,
    ) -> Iterator[AdapterContext]:
        """Carry one backbone call's inputs to the hooks (shapes: :class:`AdapterContext`)."""
        self._check_alive()
        ctx = AdapterContext(t=t, keyframes=keyframes, key_mask=key_mask, pad_mask=pad_mask, scene=scene, has_scene=has_scene)
        ctx.validate()
        ctx._static, ctx._static_timesteps = self._static_store, self._static_timesteps
        prev, self._ctx = self._ctx, ctx
        try:
            yield ctx
        finally:
            self._ctx = prev

    @contextlib.contextmanager
    def static_cache(self, timesteps: Tensor | None = None) -> Iterator[None]:
        """Inside the block, values the adapters derive from the conditions alone (not from x_t), such
        as SceneCo's scene keys/values and CaKey's keyframe projections, are computed at the first
        backbone call and reused by the next ones (:meth:`AdapterContext.static`). ``timesteps``
        ``(S,)``, the run's denoiser timesteps, lets what depends on ``t`` alone (CaKey's time path)
        be tabulated once for the run (:attr:`AdapterContext.run_timesteps`). The samplers enter it
        for one sampling run; it is emptied on exit, and it is inactive while autograd records
        (training)."""
        if self._static_store is not None:  # nested: the outer scope's store serves
            yield
            return
        self._static_store = {}
        self._static_timesteps = None if timesteps is None else torch.as_tensor(timesteps, dtype=torch.long).reshape(-1)
        try:
            yield
        finally:
            self._static_store = None
            self._static_timesteps = None

    @contextlib.contextmanager
    def disabled(self, *kinds: str) -> Iterator[None]:
        """Inside the block, skip the named kinds; with none named, run the bare backbone (no adapter
        math at all, PyTorch's fast path allowed), e.g. for the Stage 0 terms of a comparison."""
        unknown = [k for k in kinds if k not in self.layers]
        if unknown:
            raise ValueError(f"disabled({unknown}): attached kinds are {self.kinds}")
        if not kinds:
            prev, self._enabled = self._enabled, False
            try:
                yield
            finally:
                self._enabled = prev
            return
        prev_off = set(self._off)
        self._off |= set(kinds)
        try:
            yield
        finally:
            self._off = prev_off

    def trainable_parameters(self) -> list[nn.Parameter]:
        """Adapter (and extra-module) parameters with ``requires_grad``; the backbone's never."""
        return [p for p in self.parameters() if p.requires_grad]

    def freeze(self, *kinds: str) -> None:
        """Stop training the named kinds / extras (all when none is named): Stage 2 freezes CaKey."""
        for name in kinds or [*self.layers.keys(), *self.extras.keys()]:
            mod = self.layers[name] if name in self.layers else self.extras[name]
            mod.requires_grad_(False)

    def remove(self) -> None:
        """Detach every hook; the backbone's state dict and outputs are then exactly as before."""
        if self._removed:
            return
        for h in self._hooks:
            h.remove()
        self._hooks.clear()
        self._removed = True
        if _LIVE.get(self.model) is self:
            del _LIVE[self.model]

    def extra_repr(self) -> str:
        return f"kinds={self.kinds}, blocks={self.num_blocks}, spec={self.spec}"


def inject(model: nn.Module, spec: BackboneSpec | Mapping[str, Any] | None = None,
           adapters: Mapping[str, Any] | None = None) -> AdapterHandle:
    """Attach ``adapters`` (kind name -> config, applied in this order) to ``model`` at ``spec``.

    ``spec=None`` (or ``inject(model, {"cakey": ...})``) infers it
    (:func:`~sceneadapt.backbones.spec.infer_spec`): the model's own ``backbone_spec()``, or its one
    ``nn.TransformerEncoder`` with one prefix token, in whichever layout that encoder runs.

    CaKey on a small MDM, its keyframes every 5th frame of a 10-frame clip:

    >>> import torch
    >>> from sceneadapt.adapters import CaKeyConfig
    >>> from sceneadapt.backbones import MDM
    >>> mdm = MDM(latent_dim=32, num_layers=2, num_heads=4, ff_size=64, text_dim=16)
    >>> handle = inject(mdm, mdm.backbone_spec(), {"cakey": CaKeyConfig()})
    >>> x_t, x0, text_emb = torch.randn(2, 10, 263), torch.randn(2, 10, 263), torch.randn(2, 16)
    >>> t, pad = torch.tensor([3, 7]), torch.zeros(2, 10, dtype=torch.bool)
    >>> key_mask = torch.zeros(2, 10, dtype=torch.bool)
    >>> key_mask[:, ::5] = True
    >>> with handle.conditions(t=t, keyframes=x0, key_mask=key_mask, pad_mask=pad):
    ...     x0_hat = mdm(x_t, t, text_emb, pad_mask=pad)
    >>> x0_hat.shape
    torch.Size([2, 10, 263])
    """
    from sceneadapt.backbones.spec import infer_spec

    if adapters is None and isinstance(spec, Mapping):
        spec, adapters = None, spec
    live = _LIVE.get(model)
    if live is not None:
        raise ValueError(f"{type(model).__name__} already carries adapters {live.kinds}; use handle.add(kind, config)")
    if not adapters:
        raise ValueError("inject: no adapters given")
    handle = AdapterHandle(model, spec if spec is not None else infer_spec(model))
    try:
        for kind, config in adapters.items():
            handle.add(kind, config)
    except BaseException:
        handle.remove()
        raise
    _LIVE[model] = handle
    return handle
