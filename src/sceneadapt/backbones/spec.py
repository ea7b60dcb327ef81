"""``BackboneSpec``: the few facts an adapter needs to attach to a transformer motion backbone.

Adapters never edit a backbone (design principle 2): they hang forward hooks on the modules a spec
names and read per-call inputs from a context object. A spec says

- ``blocks``: a module-path pattern (``fnmatch`` style, e.g. ``"seqTransEncoder.layers.*"``) matching
  the transformer blocks in order;
- ``hook``: the submodule of each block whose *output* is "after self-attention" (``"self_attn"`` for
  PyTorch's ``TransformerEncoderLayer``, ``"norm1"`` for post-norm blocks, a custom attribute name...);
- ``layout``: ``"seq_first"`` (tokens, batch, width) or ``"batch_first"`` (batch, tokens, width);
- ``prefix_tokens``: how many condition tokens precede the motion frames (MDM: 1, the text+time token);
- ``width``: the latent width ``d``;
- ``num_blocks``: how many blocks the pattern must match (``None``: at least one).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal


@dataclass(frozen=True)
class BackboneSpec:
    blocks: str
    hook: str
    layout: Literal["seq_first", "batch_first"] = "seq_first"
    prefix_tokens: int = 1
    width: int = 512
    num_blocks: int | None = None

    def __post_init__(self) -> None:
        if self.layout not in ("seq_first", "batch_first"):
            raise ValueError(f"BackboneSpec.layout must be 'seq_first' or 'batch_first', got {self.layout!r}")
        if self.prefix_tokens < 0 or self.width <= 0:
            raise ValueError("BackboneSpec: prefix_tokens must be >= 0 and width > 0")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "BackboneSpec":
        return cls(**d)


def transformer_encoder_spec(
    encoder_path: str,
    width: int,
    *,
    num_blocks: int | None = None,
    batch_first: bool = False,
    prefix_tokens: int = 1,
    hook: str = "self_attn",
) -> BackboneSpec:
    """The spec of any model whose blocks are an ``nn.TransformerEncoder`` at ``encoder_path``.

    ``hook="self_attn"`` (default) modulates the attention output before the residual add, for
    pre- and post-norm layers alike; ``"norm1"`` is the post-norm layer's normalised residual.
    """
    return BackboneSpec(
        blocks=f"{encoder_path}.layers.*",
        hook=hook,
        layout="batch_first" if batch_first else "seq_first",
        prefix_tokens=prefix_tokens,
        width=width,
        num_blocks=num_blocks,
    )


def infer_transformer_encoder_spec(model: Any, encoder_path: str, *, prefix_tokens: int = 1, hook: str = "self_attn") -> BackboneSpec:
    """:func:`transformer_encoder_spec` with width, depth and layout read off the encoder itself."""
    encoder = model.get_submodule(encoder_path)
    first = encoder.layers[0]
    return transformer_encoder_spec(
        encoder_path,
        first.self_attn.embed_dim,
        num_blocks=len(encoder.layers),
        batch_first=bool(first.self_attn.batch_first),
        prefix_tokens=prefix_tokens,
        hook=hook,
    )


def infer_spec(model: Any, *, prefix_tokens: int = 1, hook: str = "self_attn") -> BackboneSpec:
    """The spec of ``model`` when it can be read off the model itself.

    A model with a ``backbone_spec()`` method (our :class:`~sceneadapt.backbones.MDM`) gives its own;
    otherwise the model must hold exactly one ``nn.TransformerEncoder``, whose width, depth and layout
    (``batch_first`` or not) are read from its layers (:func:`infer_transformer_encoder_spec`).
    ``prefix_tokens`` is the one fact no module records: how many condition tokens precede the motion
    frames in the sequence (MDM: 1, its text+time token).
    """
    from torch import nn

    from sceneadapt.errors import InputError

    own = getattr(model, "backbone_spec", None)
    if callable(own):
        return own()
    encoders = [name for name, m in model.named_modules() if isinstance(m, nn.TransformerEncoder)]
    if len(encoders) != 1:
        found = f"{len(encoders)} ({', '.join(repr(e) for e in encoders)})" if encoders else "none"
        raise InputError(type(model).__name__, f"cannot infer a BackboneSpec: nn.TransformerEncoder modules found: {found}; "
                                               "pass spec=BackboneSpec(...) or transformer_encoder_spec(...)")
    return infer_transformer_encoder_spec(model, encoders[0], prefix_tokens=prefix_tokens, hook=hook)
