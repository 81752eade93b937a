"""The text tokenizer of a pretrained checkpoint: a GGUF file's metadata (byte-level BPE, GPT-2
family) or a Hugging Face folder's ``tokenizer.json`` (:func:`load_hf_tokenizer`).

``tokenizer.ggml.tokens`` / ``merges`` / ``token_type`` and the special ids become a Hugging
Face ``tokenizers`` BPE (runs offline; no file is downloaded). The pre-tokenizer follows
``tokenizer.ggml.pre``: ``"gpt2"`` is GPT-2's regex split; ``"smollm"`` (SmolLM/SmolLM2, also
StarCoder-style vocabularies) first isolates every digit, as llama.cpp and SmolLM2's own
``tokenizer.json`` do. Tokens of type CONTROL (3) or USER_DEFINED (4), e.g. ``<|im_start|>``,
are special: matched whole in the text, never split.

:meth:`TextTokenizer.chat_prompt` writes SmolLM2-Instruct's ChatML prompt, the format of the
file's ``tokenizer.chat_template``, including its default system message when the
conversation starts without one. :meth:`TextTokenizer.with_added_tokens` appends new special
tokens (motion codes, tags) at ids ``vocab_size ...``, matching
:func:`third_party_models.llama_import.extend_vocab`.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
from collections.abc import Mapping, Sequence
from typing import Any

TOKEN_NORMAL, TOKEN_UNKNOWN, TOKEN_CONTROL, TOKEN_USER_DEFINED = 1, 2, 3, 4

_DEFAULT_SYSTEM_RE = re.compile(r"<\|im_start\|>system\n(.*?)<\|im_end\|>", re.S)


def build_backend(
    tokens: Sequence[str],
    merges: Sequence[str],
    token_types: Sequence[int] | None = None,
    pre: str = "gpt2",
) -> Any:
    """A ``tokenizers.Tokenizer`` for a GGUF-style byte-level BPE vocabulary.

    tokens: the vocabulary in id order (byte-level symbols, e.g. 'Ġthe').
    merges: 'left right' strings in priority order.
    token_types: GGUF token types per id (CONTROL / USER_DEFINED tokens become special).
    pre: GGUF ``tokenizer.ggml.pre``: 'gpt2' or 'smollm' (digits split individually first).
    """
    from tokenizers import AddedToken, Tokenizer, decoders, models, pre_tokenizers

    vocab = {tok: i for i, tok in enumerate(tokens)}
    if len(vocab) != len(tokens):
        raise ValueError("tokenizer: the GGUF token list has duplicates")
    pairs = [tuple(m.split(" ", 1)) for m in merges]
    backend = Tokenizer(models.BPE(vocab=vocab, merges=pairs, fuse_unk=False))
    byte_level = pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=True)
    if pre in ("smollm", "starcoder", "refact", "codeshell"):
        backend.pre_tokenizer = pre_tokenizers.Sequence(
            [pre_tokenizers.Digits(individual_digits=True), byte_level]
        )
    elif pre in ("gpt2", "default", None):
        backend.pre_tokenizer = byte_level
    else:
        raise ValueError(f"tokenizer: GGUF tokenizer.ggml.pre {pre!r} is not implemented")
    backend.decoder = decoders.ByteLevel()
    special = [
        AddedToken(tokens[i], special=True, normalized=False)
        for i, t in enumerate(token_types or ())
        if t in (TOKEN_CONTROL, TOKEN_USER_DEFINED)
    ]
    backend.add_special_tokens(special)
    return backend


@dataclasses.dataclass(frozen=True)
class TextTokenizer:
    """Byte-level BPE text tokenizer with special ids and the ChatML chat format.

    backend: the ``tokenizers.Tokenizer``; bos_id/eos_id/pad_id/unk_id: special ids (or None);
    default_system: system message inserted when a chat starts without one (None: none);
    add_bos: whether :meth:`encode` puts ``bos_id`` first unless told otherwise.
    """

    backend: Any
    bos_id: int | None
    eos_id: int | None
    pad_id: int | None = None
    default_system: str | None = None
    add_bos: bool = False
    unk_id: int | None = None

    @property
    def vocab_size(self) -> int:
        return self.backend.get_vocab_size(with_added_tokens=True)

    @property
    def special_ids(self) -> tuple[int, ...]:
        """Ids of the special (control) tokens: never plain text."""
        return tuple(
            sorted(i for i, t in self.backend.get_added_tokens_decoder().items() if t.special)
        )

    def encode(self, text: str, add_bos: bool | None = None) -> list[int]:
        """Text -> ids; special tokens written in the text (e.g. '<|im_end|>') become their id.
        add_bos: put ``bos_id`` first (None: the tokenizer's own ``add_bos`` flag; a fragment
        of a longer sequence, e.g. a prompt's text segment, passes False)."""
        ids = self.backend.encode(text, add_special_tokens=False).ids
        if (self.add_bos if add_bos is None else add_bos) and self.bos_id is not None:
            ids = [self.bos_id, *ids]
        return ids

    def decode(self, ids: Sequence[int], skip_special: bool = False) -> str:
        """Ids -> text (byte-level: any id sequence of whole characters decodes exactly)."""
        return self.backend.decode([int(i) for i in ids], skip_special_tokens=skip_special)

    def token_to_id(self, token: str) -> int | None:
        return self.backend.token_to_id(token)

    def id_to_token(self, i: int) -> str | None:
        return self.backend.id_to_token(int(i))

    def chat_prompt(
        self,
        messages: str | Sequence[Mapping[str, str]],
        add_generation_prompt: bool = True,
    ) -> str:
        """ChatML text: ``<|im_start|>{role}\\n{content}<|im_end|>\\n`` per message, then
        ``<|im_start|>assistant\\n``. A plain string is one user message."""
        if isinstance(messages, str):
            messages = [{"role": "user", "content": messages}]
        parts = []
        if messages and messages[0]["role"] != "system" and self.default_system is not None:
            parts.append(f"<|im_start|>system\n{self.default_system}<|im_end|>\n")
        for m in messages:
            parts.append(f"<|im_start|>{m['role']}\n{m['content']}<|im_end|>\n")
        if add_generation_prompt:
            parts.append("<|im_start|>assistant\n")
        return "".join(parts)

    def with_added_tokens(self, new_tokens: Sequence[str]) -> TextTokenizer:
        """A copy with ``new_tokens`` appended as special tokens at ids vocab_size, +1, ...

        Raises ValueError if one exists already (its id would not be the appended one)."""
        from tokenizers import AddedToken, Tokenizer

        clash = [t for t in new_tokens if self.backend.token_to_id(t) is not None]
        if clash or len(set(new_tokens)) != len(new_tokens):
            raise ValueError(f"with_added_tokens: already in the vocabulary or repeated: {clash}")
        backend = Tokenizer.from_str(self.backend.to_str())
        start = self.vocab_size
        backend.add_special_tokens(
            [AddedToken(t, special=True, normalized=False) for t in new_tokens]
        )
        for i, t in enumerate(new_tokens):
            if backend.token_to_id(t) != start + i:
                raise ValueError(f"with_added_tokens: {t!r} got id {backend.token_to_id(t)}")
        return dataclasses.replace(self, backend=backend)


def tokenizer_from_gguf_metadata(meta: Mapping[str, Any]) -> TextTokenizer:
    """A TextTokenizer from GGUF metadata (as :func:`llama_import.read_gguf` returns)."""
    model = meta.get("tokenizer.ggml.model")
    if model != "gpt2":
        raise ValueError(
            f"GGUF tokenizer.ggml.model {model!r}: only byte-level BPE ('gpt2') is implemented"
        )
    backend = build_backend(
        list(meta["tokenizer.ggml.tokens"]),
        list(meta["tokenizer.ggml.merges"]),
        list(meta.get("tokenizer.ggml.token_type", ())),
        meta.get("tokenizer.ggml.pre", "gpt2"),
    )
    template = meta.get("tokenizer.chat_template") or ""
    found = _DEFAULT_SYSTEM_RE.search(template)
    opt = lambda k: None if meta.get(k) is None else int(meta[k])  # noqa: E731
    return TextTokenizer(
        backend=backend,
        bos_id=opt("tokenizer.ggml.bos_token_id"),
        eos_id=opt("tokenizer.ggml.eos_token_id"),
        pad_id=opt("tokenizer.ggml.padding_token_id"),
        default_system=found.group(1) if found else None,
        add_bos=bool(meta.get("tokenizer.ggml.add_bos_token", False)),
        unk_id=opt("tokenizer.ggml.unknown_token_id"),
    )


def load_gguf_tokenizer(path: str) -> TextTokenizer:
    """The text tokenizer of a GGUF file."""
    from third_party_models.llama_import import read_gguf

    return tokenizer_from_gguf_metadata(read_gguf(path, tensors=False)[0])


def _read_json(path: str) -> dict:
    if not os.path.isfile(path):
        return {}
    try:
        with open(path) as f:
            d = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: not readable JSON ({e})") from None
    if not isinstance(d, dict):
        raise ValueError(f"{path}: expected a JSON object")
    return d


def load_hf_tokenizer(folder: str) -> TextTokenizer:
    """The text tokenizer of a Hugging Face model folder: its ``tokenizer.json``, with the
    special ids of ``tokenizer_config.json`` (``bos_token`` / ``eos_token`` / ``pad_token`` /
    ``unk_token``, ``add_bos_token``, ``chat_template``), else ``special_tokens_map.json``,
    else ``config.json`` (``bos_token_id`` ...; of a list, the first).

    Without ``add_bos_token`` the flag is what ``tokenizer.json``'s post-processor does (a
    Llama-3-style template puts BOS first). Raises ValueError for a missing tokenizer.json, a
    special token the vocabulary lacks, or token ids with holes (the motion tokens are
    appended at ``vocab_size``, which must be the first unused id)."""
    from tokenizers import Tokenizer

    path = os.path.join(folder, "tokenizer.json")
    if not os.path.isfile(path):
        raise ValueError(f"{folder}: no tokenizer.json (the Hugging Face tokenizer file)")
    try:
        backend = Tokenizer.from_file(path)
    except Exception as e:  # tokenizers raises a bare Exception for a bad file
        raise ValueError(f"{path}: not a Hugging Face tokenizer file ({e})") from None
    ids = set(backend.get_vocab(with_added_tokens=True).values())
    n = backend.get_vocab_size(with_added_tokens=True)
    if ids != set(range(n)):
        raise ValueError(
            f"{path}: token ids are not 0..{n - 1} without holes (max id {max(ids, default=-1)})"
        )
    tcfg = _read_json(os.path.join(folder, "tokenizer_config.json"))
    smap = _read_json(os.path.join(folder, "special_tokens_map.json"))
    mcfg = _read_json(os.path.join(folder, "config.json"))

    def special(name: str) -> int | None:
        for source, d in (("tokenizer_config.json", tcfg), ("special_tokens_map.json", smap)):
            tok = d.get(f"{name}_token")
            if isinstance(tok, dict):  # an AddedToken written out: {"content": ...}
                tok = tok.get("content")
            if isinstance(tok, str):
                i = backend.token_to_id(tok)
                if i is None:
                    raise ValueError(
                        f"{os.path.join(folder, source)}: {name}_token {tok!r} is not in "
                        f"tokenizer.json's vocabulary"
                    )
                return int(i)
        i = mcfg.get(f"{name}_token_id")
        if isinstance(i, list):
            i = i[0] if i else None
        if i is None:
            return None
        if not (isinstance(i, int) and 0 <= i < n):
            raise ValueError(f"{folder}/config.json: {name}_token_id {i!r} is not an id < {n}")
        return int(i)

    bos = special("bos")
    add_bos = tcfg.get("add_bos_token")
    if not isinstance(add_bos, bool):
        # what the post-processor does to a text (Llama-3: BOS first)
        probe = backend.encode("a", add_special_tokens=True).ids
        add_bos = bos is not None and bool(probe) and probe[0] == bos
    template = tcfg.get("chat_template") or ""
    if not isinstance(template, str):  # a list of named templates
        template = next((t.get("template", "") for t in template if isinstance(t, dict)), "")
    found = _DEFAULT_SYSTEM_RE.search(template)
    return TextTokenizer(
        backend=backend,
        bos_id=bos,
        eos_id=special("eos"),
        pad_id=special("pad"),
        default_system=found.group(1) if found else None,
        add_bos=add_bos,
        unk_id=special("unk"),
    )


def load_pretrained_tokenizer(ref: str) -> TextTokenizer:
    """The tokenizer of a pretrained checkpoint: a ``.gguf`` file's or a Hugging Face folder's
    (what a work directory's ``text_tokenizer.ref`` names)."""
    if os.path.isdir(ref):
        return load_hf_tokenizer(ref)
    if os.path.isfile(ref):
        return load_gguf_tokenizer(ref)
    raise ValueError(f"{ref}: no such GGUF file or Hugging Face folder")
