"""The compositional motion tokenizer: five body-part VQ-VAEs (and a whole-body baseline).

from hvla_jax.tokenizer import load_tokenizer, encode, decode, replace_part, mask_part
tok = load_tokenizer("runs/tokenizer")
tokens = encode(tok, clip.joints)            # [T/4, 5] int32, parts in token order
joints = decode(tok, tokens)                 # [T, 15, 3]
"""

from hvla_jax.tokenizer.api import (
    MASK,
    MotionTokenizer,
    decode,
    encode,
    mask_part,
    reconstruct,
    replace_part,
)
from hvla_jax.tokenizer.runner import load_tokenizer, train

__all__ = [
    "MASK",
    "MotionTokenizer",
    "decode",
    "encode",
    "load_tokenizer",
    "mask_part",
    "reconstruct",
    "replace_part",
    "train",
]
