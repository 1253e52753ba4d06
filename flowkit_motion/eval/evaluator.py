"""Motion evaluators: an :class:`ActionRecognizer` plus what it expects of its input.

An evaluator is tied to one skeleton, frame rate and window length (60 frames at 20 fps)
and one preprocessing, applied to every motion before the network (real or generated, so
the two are treated alike):

- ``"root-xyz"``: subtract the first frame's root position (HumanAct12 / Action2Motion);
- ``"facing-z,root-xyz"``: first rotate about Y so the first frame faces +Z
  (:func:`flowkit_motion.data.canonicalize_facing`), then subtract the root. Bandai-Namco-2
  clips face every direction; without this the network would have to learn heading
  invariance from 2,300 clips to tell "wave-left-hand" from "wave-right-hand".

Both are idempotent, so motions that were already root-centred or canonicalised (as the
data windows are) get exactly the same features.

Files (``torch.save`` of plain dicts, loaded with ``weights_only=True``) carry the
weights, the architecture, label names, skeleton / fps / length / preprocessing, the data
and preprocessing versions the evaluator was trained on, and a SHA-256 of the weights
that is checked on load. The skeleton is stored twice: its name (``"skeleton"``) and its
full description (``"skeleton_description"``, :meth:`flowkit_motion.data.Skeleton.to_dict`),
so an evaluator of a skeleton no registry knows (a ``bvh-folder`` dataset's) rebuilds it
on load; files written before the description was stored hold the name only and load
through the skeleton registry.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
from pathlib import Path
from typing import Any, Iterator, Mapping, Optional, Sequence, Union

import numpy as np
import torch

from flowkit.checksum import load_failure, sha256_file
from flowkit.cli_errors import CorruptFileError
from flowkit.fileio import atomic_path
from flowkit_motion.data import canonicalize_facing
from flowkit_motion.data.humanact12 import CLASS_NAMES
from flowkit_motion.data.skeletons import get_skeleton
from flowkit_motion.eval.model import EMBEDDING_DIM, ActionRecognizer

FILE_FORMAT = "flowkit-motion-evaluator"
FILE_FORMAT_VERSION = 1
PREPROCESSINGS = ("root-xyz", "facing-z,root-xyz")

HUMANACT12_FILE = "action_recognition_model_humanact12.tar"
HUMANACT12_SHA256 = "e2d231fd8a425bc642d4c342466d5eaae2ae16e8a67e8dd253820ef5512d7bca"


@contextlib.contextmanager
def single_thread() -> Iterator[None]:
    """Run torch on one thread inside the block (restored after).

    The GRU's per-step matrix products (batch x 128 x 384) are too small to split: a second
    OpenMP thread only spin-waits for the first, which costs CPU time on a loaded machine
    and gains nothing on an idle one.
    """
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def state_checksum(state: Mapping[str, torch.Tensor]) -> str:
    """SHA-256 over the (name, dtype, shape, bytes) of every tensor, in name order."""
    h = hashlib.sha256()
    for name in sorted(state):
        t = state[name].detach().cpu().contiguous()
        h.update(f"{name}\0{t.dtype}\0{tuple(t.shape)}\0".encode())
        h.update(t.numpy().tobytes())
    return h.hexdigest()


class MotionEvaluator:
    """Features (B, 30) and logits (B, C) for motions (B, length, J, 3) in metres.

    Args:
        model: the network (input size J * 3).
        name: evaluator name ("bandai-namco-2", "humanact12").
        skeleton: the skeleton the motions must use: a registered name, a
            :meth:`~flowkit_motion.data.Skeleton.to_dict` description or a Skeleton.
        fps: frame rate the motions must have.
        length: frames per motion.
        label_names: the C action names, in logit order.
        preprocess: one of :data:`PREPROCESSINGS`.
        meta: provenance (data version, training report, ...), saved with the file.

    Example:
        >>> ev = load_evaluator("humanact12")             # doctest: +SKIP
        >>> ev.features(np.zeros((2, 60, 24, 3))).shape   # doctest: +SKIP
        torch.Size([2, 30])
    """

    def __init__(
        self,
        model: ActionRecognizer,
        *,
        name: str,
        skeleton: Any,
        fps: float,
        length: int,
        label_names: Sequence[str],
        preprocess: str,
        meta: Optional[Mapping[str, Any]] = None,
    ) -> None:
        if preprocess not in PREPROCESSINGS:
            raise ValueError(f"preprocess must be one of {PREPROCESSINGS}, got {preprocess!r}")
        if len(label_names) != model.num_classes:
            raise ValueError(f"label_names has {len(label_names)} names but the model has {model.num_classes} classes")
        self.skeleton = get_skeleton(skeleton)
        if self.skeleton.num_joints * 3 != model.input_size:
            raise ValueError(
                f"skeleton {self.skeleton.name!r} has {self.skeleton.num_joints} joints but the model expects "
                f"{model.input_size // 3}"
            )
        self.model = model.eval()
        self.name = name
        self.fps = float(fps)
        self.length = int(length)
        self.label_names = [str(n) for n in label_names]
        self.preprocess = preprocess
        self.meta = dict(meta or {})

    @property
    def num_classes(self) -> int:
        return self.model.num_classes

    @property
    def num_joints(self) -> int:
        return self.skeleton.num_joints

    @property
    def feature_dim(self) -> int:
        return EMBEDDING_DIM

    @property
    def checksum(self) -> str:
        return state_checksum(self.model.state_dict())

    # -- input -----------------------------------------------------------------------------
    def check_motions(self, x: Any, name: str = "motions") -> np.ndarray:
        """Require finite (B, length, J, 3) positions for this evaluator; return float32 numpy."""
        if isinstance(x, torch.Tensor):
            x = x.detach().cpu().numpy()
        x = np.asarray(x)
        if x.ndim != 4 or x.shape[-1] != 3:
            raise ValueError(f"{name} must have shape (B, T, J, 3), got {tuple(x.shape)}")
        if not np.issubdtype(x.dtype, np.floating):
            raise ValueError(f"{name} must be floating-point positions, got dtype {x.dtype}")
        if x.shape[0] == 0:
            raise ValueError(f"{name} is empty")
        if x.shape[2] != self.num_joints:
            raise ValueError(
                f"{name} have {x.shape[2]} joints but the {self.name} evaluator expects "
                f"{self.num_joints} ({self.skeleton.name})"
            )
        if x.shape[1] != self.length:
            raise ValueError(
                f"{name} have {x.shape[1]} frames but the {self.name} evaluator expects exactly "
                f"{self.length} (no cropping or padding is done here)"
            )
        bad = ~np.isfinite(x).all(axis=(1, 2, 3))
        if bad.any():
            raise ValueError(
                f"{name} contain NaN or inf in {int(bad.sum())} motion(s), e.g. index {int(np.argmax(bad))}"
            )
        return x.astype(np.float32, copy=False)

    def check_skeleton(self, skeleton: Any, where: str) -> None:
        """Require ``skeleton`` to have this evaluator's joints and parents (ValueError naming both).

        Args:
            skeleton: a Skeleton (of samples, a run or a dataset).
            where: what it belongs to, the start of the message.
        """
        if not skeleton.same_joints(self.skeleton):
            same_name = skeleton.name == self.skeleton.name
            raise ValueError(
                f"{where}: skeleton {skeleton.name!r} but the {self.name} evaluator needs "
                f"{self.skeleton.name!r}"
                + (
                    f" ({skeleton.num_joints} joints, the evaluator's {self.skeleton.num_joints})"
                    if not same_name or skeleton.num_joints != self.skeleton.num_joints
                    else " (same name, other joints or parents)"
                )
            )

    def check_samples(self, samples: Any, where: str = "samples") -> None:
        """Require a MotionSamples' skeleton, fps, length and label names to fit this evaluator."""
        self.check_skeleton(samples.skeleton, where)
        if abs(float(samples.fps) - self.fps) > 1e-6:
            raise ValueError(
                f"{where}: {samples.fps:g} fps but the {self.name} evaluator needs {self.fps:g} fps "
                "(resample first; nothing is resampled silently)"
            )
        self.check_motions(samples.positions, f"{where}: positions")
        labels = np.asarray(samples.labels)
        if (labels >= 0).any():
            if list(samples.label_names) != self.label_names:
                raise ValueError(
                    f"{where}: label names {list(samples.label_names)} differ from the {self.name} "
                    f"evaluator's {self.label_names}"
                )
            if (labels < 0).any():
                raise ValueError(
                    f"{where}: {int((labels < 0).sum())} of {len(labels)} motions have no label (-1); "
                    "a file must be all labelled (conditional) or all -1 (unconditional)"
                )

    def prepare(self, x: Any) -> torch.Tensor:
        """Checked motions -> preprocessed network input (B, length, J * 3)."""
        x = self.check_motions(x).copy()
        if self.preprocess.startswith("facing-z"):
            for i in range(x.shape[0]):
                x[i] = canonicalize_facing(x[i], self.skeleton)
        x = x - x[:, :1, self.skeleton.root : self.skeleton.root + 1, :]
        return torch.from_numpy(np.ascontiguousarray(x)).flatten(2)

    # -- outputs ---------------------------------------------------------------------------
    @torch.no_grad()
    def _run(self, x: Any, batch_size: int) -> tuple[torch.Tensor, torch.Tensor]:
        inp = self.prepare(x)
        feats = []
        with single_thread():
            for s in range(0, inp.shape[0], batch_size):
                feats.append(self.model.features(inp[s : s + batch_size]))
            f = torch.cat(feats)
            return f, self.model.linear2(f)

    def features(self, x: Any, batch_size: int = 1024) -> torch.Tensor:
        """(B, length, J, 3) motions -> (B, 30) features."""
        return self._run(x, batch_size)[0]

    def logits(self, x: Any, batch_size: int = 1024) -> torch.Tensor:
        """(B, length, J, 3) motions -> (B, C) class logits."""
        return self._run(x, batch_size)[1]

    def features_and_logits(self, x: Any, batch_size: int = 1024) -> tuple[torch.Tensor, torch.Tensor]:
        """Both at the cost of one forward pass."""
        return self._run(x, batch_size)

    def predict(self, x: Any) -> list[str]:
        """Predicted action names."""
        return [self.label_names[i] for i in self.logits(x).argmax(1).tolist()]

    # -- files -----------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        state = {k: v.detach().cpu().clone() for k, v in self.model.state_dict().items()}
        return {
            "format": FILE_FORMAT,
            "format_version": FILE_FORMAT_VERSION,
            "name": self.name,
            "arch": {
                "input_size": self.model.input_size,
                "num_classes": self.model.num_classes,
                "hidden_size": self.model.recurrent.hidden_size,
                "num_layers": self.model.recurrent.num_layers,
            },
            "skeleton": self.skeleton.name,
            "skeleton_description": self.skeleton.to_dict(),
            "fps": self.fps,
            "length": self.length,
            "label_names": list(self.label_names),
            "preprocess": self.preprocess,
            # "file" is where this copy was loaded from: set again on load, never stored (no machine paths in files)
            "meta": _plain({k: v for k, v in self.meta.items() if k != "file"}),
            "state_dict": state,
            "checksum": state_checksum(state),
        }

    def save(self, path: Union[str, os.PathLike]) -> Path:
        """Write the evaluator file atomically (temp file + os.replace)."""
        with atomic_path(path) as tmp:
            torch.save(self.to_dict(), tmp)
        return Path(path)

    @classmethod
    def load(cls, path: Union[str, os.PathLike]) -> "MotionEvaluator":
        """Read an evaluator file written by :meth:`save`; checks format and weight checksum."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"evaluator file {path} does not exist")
        try:
            d = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:
            raise CorruptFileError(f"{path}: not a readable evaluator file ({load_failure(exc)})") from exc
        if not isinstance(d, dict) or d.get("format") != FILE_FORMAT:
            raise ValueError(f"{path}: not a {FILE_FORMAT} file")
        if d.get("format_version") != FILE_FORMAT_VERSION:
            raise ValueError(
                f"{path}: format version {d.get('format_version')} (this code reads {FILE_FORMAT_VERSION})"
            )
        state = d["state_dict"]
        if state_checksum(state) != d["checksum"]:
            raise CorruptFileError(f"{path}: weight checksum mismatch (file corrupted or edited)")
        arch = d["arch"]
        model = ActionRecognizer(arch["input_size"], arch["num_classes"], arch["hidden_size"], arch["num_layers"])
        model.load_state_dict(state)
        meta = dict(d.get("meta") or {})
        meta["file"] = str(path)
        skeleton = d.get("skeleton_description") or d["skeleton"]  # files of older versions: the name only
        try:
            skeleton = get_skeleton(skeleton)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None
        if skeleton.name != d["skeleton"]:
            raise ValueError(f"{path}: skeleton description {skeleton.name!r} and name {d['skeleton']!r} disagree")
        return cls(
            model,
            name=d["name"],
            skeleton=skeleton,
            fps=d["fps"],
            length=d["length"],
            label_names=d["label_names"],
            preprocess=d["preprocess"],
            meta=meta,
        )

    def describe(self) -> dict[str, Any]:
        """Small JSON-ready summary (for reports)."""
        return {
            "name": self.name,
            "skeleton": self.skeleton.name,
            "fps": self.fps,
            "length": self.length,
            "classes": self.num_classes,
            "preprocess": self.preprocess,
            "checksum": self.checksum[:16],
            **{k: v for k, v in self.meta.items() if k in ("file", "data", "test_accuracy", "version")},
        }


def _plain(x: Any) -> Any:
    """Restrict metadata to what ``weights_only`` loading accepts (dict/list/str/number/bool/None)."""
    if isinstance(x, Mapping):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating,)):
        return float(x)
    if isinstance(x, (str, int, float, bool)) or x is None:
        return x
    return str(x)


def shared_data_dir() -> Path:
    """``$FLOWKIT_DATA``, else ``$FLOWKIT_SHARED/data``, else ``<project>/../shared/data``."""
    if os.environ.get("FLOWKIT_DATA"):
        return Path(os.environ["FLOWKIT_DATA"])
    if os.environ.get("FLOWKIT_SHARED"):
        return Path(os.environ["FLOWKIT_SHARED"]) / "data"
    return Path(__file__).resolve().parents[2].parent / "shared" / "data"


def load_humanact12_evaluator(path: Union[str, os.PathLike, None] = None, verify: bool = True) -> MotionEvaluator:
    """The pretrained Action2Motion HumanAct12 recogniser (weights only).

    Args:
        path: the checkpoint (default: ``<data>/action2motion-evaluator/action_recognition_model_humanact12.tar``).
        verify: check the file's SHA-256 against the published one.

    Returns:
        A MotionEvaluator for (B, 60, 24, 3) SMPL joints at 20 fps, 12 classes.
    """
    path = Path(path) if path is not None else shared_data_dir() / "action2motion-evaluator" / HUMANACT12_FILE
    if not path.is_file():
        raise FileNotFoundError(f"HumanAct12 evaluator checkpoint {path} does not exist")
    if verify:
        digest = sha256_file(path)
        if digest != HUMANACT12_SHA256:
            raise ValueError(
                f"{path}: SHA-256 {digest[:16]}... is not the published checkpoint's {HUMANACT12_SHA256[:16]}..."
            )
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise CorruptFileError(f"{path}: cannot be read as a weights-only checkpoint ({load_failure(exc)})") from exc
    state = ckpt.get("model") if isinstance(ckpt, dict) else None
    if not isinstance(state, dict):
        raise ValueError(f"{path}: expected a dict with a 'model' state dict, got keys {list(ckpt)[:5]}")
    w = state["recurrent.weight_ih_l0"]
    model = ActionRecognizer(w.shape[1], state["linear2.weight"].shape[0])
    model.load_state_dict(state)  # strict: names and shapes must match exactly
    return MotionEvaluator(
        model,
        name="humanact12",
        skeleton="smpl-24",
        fps=20.0,
        length=60,
        label_names=CLASS_NAMES,  # the checkpoint's logits are in the dataset's class order
        preprocess="root-xyz",
        meta={
            "file": str(path),
            "source": f"Action2Motion pretrained (iteration {ckpt.get('iteration')})",
            "version": "a2m-humanact12",
        },
    )
