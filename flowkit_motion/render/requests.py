"""The viewer API's request bodies: parsing and validation, before anything is sampled.

:func:`parse_request` turns the JSON body of ``POST /api/sample`` (and ``.npz``,
``.bvh.zip``) into sampling arguments, or refuses it with :class:`BadRequest` (HTTP 400,
a one-line message naming the key). It takes the limits and the run's vocabulary
(labels, styles, samplers, skeleton) as arguments; :meth:`ViewerApp.parse
<flowkit_motion.render.server.ViewerApp.parse>` passes its own. See docs/viewer.md.

Example:
    >>> euler = {"name": "euler", "options": {"steps": {"type": "int", "default": 10, "min": 1, "max": 100}}}
    >>> rules = dict(max_n=8, labels=["walk", "run"], conditional=True, styles=None, supports_guidance=False,
    ...              max_guidance=20.0, samplers=[euler], default_sampler="euler", max_steps=100,
    ...              skeleton=None, fps=20.0)
    >>> req = parse_request(b'{"n": 2, "label": "run", "steps": 8, "seed": 0}', **rules)
    >>> req["label"], req["sampler"], req["seed"]
    ('run', {'name': 'euler', 'steps': 8}, 0)
    >>> parse_request(b'{"n": 9}', **rules)
    Traceback (most recent call last):
    ...
    flowkit_motion.render.requests.BadRequest: n: expected 1 <= n <= 8, got 9
"""

from __future__ import annotations

import json
import math
import secrets
from typing import Any, Dict, List, Optional, Sequence

from flowkit_motion.method.given import parse_clip
from flowkit_motion.method.long_segments import MAX_SECONDS, parse_sequence

__all__ = ["BadRequest", "MAX_BODY_BYTES", "MAX_CLIP_BODY_BYTES", "OPTION_BOUNDS", "parse_request"]

MAX_BODY_BYTES = 16 * 1024
# a body with a start or end clip (BVH text) may be this large: two of the dataset's clips
# (95 % are under 320 kB, the largest 615 kB)
MAX_CLIP_BODY_BYTES = 2 * 1024 * 1024
_REQUEST_KEYS = (
    "n",
    "label",
    "style",
    "sampler",
    "steps",
    "eta",
    "guidance",
    "seed",
    "options",
    "seconds",
    "sequence",
    "start",
    "end",
)
# numeric sampler options a request may set, and their range: a tolerance below the
# adaptive sampler's default (1e-5) costs minutes per request (1e-7: 73 s for 100 motions)
OPTION_BOUNDS = {"rtol": (1e-5, 1.0), "atol": (1e-5, 1.0), "shift": (1e-2, 1e2)}


class BadRequest(ValueError):
    """A request the API refuses (HTTP 400); the message is one line."""


def _int(body: Dict[str, Any], key: str, lo: int, hi: int) -> int:
    v = body[key]
    if isinstance(v, bool) or not isinstance(v, int):
        raise BadRequest(f"{key}: expected an integer, got {json.dumps(v)}")
    if not lo <= v <= hi:
        raise BadRequest(f"{key}: expected {lo} <= {key} <= {hi}, got {v}")
    return v


def _float(body: Dict[str, Any], key: str, lo: float, hi: float) -> float:
    v = body[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise BadRequest(f"{key}: expected a number, got {json.dumps(v)}")
    if not lo <= v <= hi:
        raise BadRequest(f"{key}: expected {lo:g} <= {key} <= {hi:g}, got {v:g}")
    return float(v)


def parse_request(
    raw: bytes,
    *,
    max_n: int,
    labels: Sequence[str],
    conditional: bool,
    styles: Optional[Sequence[str]],
    supports_guidance: bool,
    max_guidance: float,
    samplers: List[Dict[str, Any]],
    default_sampler: Optional[str],
    max_steps: int,
    skeleton: Any,
    fps: float,
) -> Dict[str, Any]:
    """Validate a request body; returns the sampling arguments.

    Args:
        raw: the request body (JSON).
        max_n: most motions per request; max_steps: most sampler steps; max_guidance: the
            largest guidance scale.
        labels: the run's action names; conditional: whether a request may name one.
        styles: the run's style names, or None when it has none.
        supports_guidance: whether a request may set ``guidance``.
        samplers: ``[{"name", "options"}]`` as ``GET /api/info`` lists them;
            default_sampler: the name used when the body names none.
        skeleton, fps: the run's, which a ``start`` / ``end`` clip must match.

    Returns:
        ``n``, ``label``, ``style``, ``guidance``, ``seed`` (drawn when not given),
        ``sampler`` (name and overrides), ``seconds``, ``sequence``, ``start``, ``end``
        (the clips as positions).

    Raises:
        BadRequest: malformed JSON, unknown keys, wrong types or values out of range,
            a body over :data:`MAX_BODY_BYTES` without a clip (over
            :data:`MAX_CLIP_BODY_BYTES` with one), a clip that is not BVH of the run's skeleton.
    """
    if len(raw) > MAX_CLIP_BODY_BYTES:
        raise BadRequest(f"body: {len(raw)} bytes is over the limit of {MAX_CLIP_BODY_BYTES}")
    try:
        body = json.loads(raw.decode("utf-8"))
    except ValueError as exc:  # also an integer past Python's digit limit
        # one line, without Python's advice on its digit limit
        reason = str(exc).splitlines()[0].split("; use sys.")[0]
        raise BadRequest(f"body: not valid JSON ({reason})") from None
    if not isinstance(body, dict):
        raise BadRequest(f"body: expected a JSON object, got {type(body).__name__}")
    if len(raw) > MAX_BODY_BYTES and body.get("start") is None and body.get("end") is None:
        raise BadRequest(
            f"body: {len(raw)} bytes is over the limit of {MAX_BODY_BYTES}"
            f" ({MAX_CLIP_BODY_BYTES} with a start or end clip)"
        )
    unknown = sorted(set(body) - set(_REQUEST_KEYS))
    if unknown:
        raise BadRequest(f"unknown key(s) {', '.join(unknown)}; known: {', '.join(_REQUEST_KEYS)}")
    if "n" not in body:
        raise BadRequest("n: missing (number of motions)")
    req: Dict[str, Any] = {"n": _int(body, "n", 1, max_n)}
    label = body.get("label")
    if label is not None:
        if not conditional:
            raise BadRequest("label: this run is unconditional; leave label out")
        if isinstance(label, bool) or not isinstance(label, (str, int)):
            raise BadRequest(f"label: expected an action name, got {json.dumps(label)}")
        if isinstance(label, int):
            label = labels[_int(body, "label", 0, len(labels) - 1)]
        elif label not in labels:
            raise BadRequest(f"label: unknown action {label!r}; valid: {', '.join(labels)}")
    req["label"] = label
    style = body.get("style")
    if style is not None:
        if styles is None:
            raise BadRequest("style: this run has no styles; leave style out")
        if not isinstance(style, str) or style not in styles:
            raise BadRequest(f"style: unknown style {json.dumps(style)}; valid: {', '.join(styles)}")
    req["style"] = style
    guidance = body.get("guidance")
    if guidance is not None:
        if not supports_guidance:
            raise BadRequest("guidance: this run does not support guidance; leave guidance out")
        guidance = _float(body, "guidance", 0.0, max_guidance)
    req["guidance"] = guidance
    seed = body.get("seed")
    req["seed"] = secrets.randbelow(2**31) if seed is None else _int(body, "seed", 0, 2**63 - 1)
    req["sampler"] = _sampler_overrides(body, samplers, default_sampler, max_steps)
    _long_take(body, req, skeleton, fps)
    return req


def _long_take(body: Dict[str, Any], req: Dict[str, Any], skeleton: Any, fps: float) -> None:
    """``seconds`` (a take of that length) or ``sequence`` ("walk:4,run:3[:style]"): docs/long-takes.md."""
    req["seconds"] = None if body.get("seconds") is None else _float(body, "seconds", 0.1, MAX_SECONDS)
    sequence = body.get("sequence")
    if sequence is not None:
        if not isinstance(sequence, str):
            raise BadRequest(f"sequence: expected text like 'walk:4,run:3', got {json.dumps(sequence)}")
        if req["seconds"] is not None or req["label"] is not None:
            raise BadRequest("sequence: names its own actions and lengths; leave seconds and label out")
        try:
            segments = parse_sequence(sequence, "sequence")
        except ValueError as exc:
            raise BadRequest(str(exc)) from None
        if sum(seg.seconds for seg in segments) > MAX_SECONDS:
            raise BadRequest(f"sequence: longer than the maximum of {MAX_SECONDS:g} s")
    req["sequence"] = sequence
    for key in ("start", "end"):
        text = body.get(key)
        if text is not None:
            if not isinstance(text, str):
                raise BadRequest(f"{key}: expected a clip's BVH text, got {type(text).__name__}")
            if req["seconds"] is None and sequence is None:
                raise BadRequest(f"{key}: give seconds or sequence for the take around the clip")
            try:
                text = parse_clip(text, skeleton, float(fps), key)
            except ValueError as exc:
                raise BadRequest(str(exc).splitlines()[0]) from None
        req[key] = text


def _sampler_overrides(
    body: Dict[str, Any], samplers: List[Dict[str, Any]], default: Optional[str], max_steps: int
) -> Dict[str, Any]:
    names = [s["name"] for s in samplers]
    name = body.get("sampler")
    if name is None:
        name = default
    elif not isinstance(name, str) or name not in names:
        raise BadRequest(f"sampler: unknown or incompatible sampler {json.dumps(name)}; valid: {', '.join(names)}")
    options = next(s["options"] for s in samplers if s["name"] == name)
    out: Dict[str, Any] = {"name": name}
    for key in ("steps", "eta"):
        if body.get(key) is None:
            continue
        if key not in options:
            raise BadRequest(f"{key}: sampler {name!r} has no option {key!r}")
        out[key] = _int(body, "steps", 1, max_steps) if key == "steps" else _float(body, "eta", 0.0, 10.0)
    extra = body.get("options")
    if extra is not None:
        if not isinstance(extra, dict):
            raise BadRequest(f"options: expected an object of sampler options, got {json.dumps(extra)}")
        for key, value in extra.items():
            if key not in options or key in ("steps", "eta"):
                raise BadRequest(f"options: sampler {name!r} has no option {key!r} (steps and eta are top-level keys)")
            want = options[key]["type"]
            ok = {
                "bool": isinstance(value, bool),
                "str": isinstance(value, str),
                "int": isinstance(value, int) and not isinstance(value, bool),
                "float": isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value),
            }[want]
            if not ok:
                raise BadRequest(f"options.{key}: expected {want}, got {json.dumps(value)}")
            lo, hi = OPTION_BOUNDS.get(key, (None, None))
            if lo is not None and not lo <= value <= hi:
                raise BadRequest(f"options.{key}: expected {lo:g} <= {key} <= {hi:g}, got {value:g}")
            out[key] = value
    return out
