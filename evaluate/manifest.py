"""The run manifest of ``python -m evaluate``: what the episodes in an output folder were played with.

``<out>/manifest.json`` is written (atomically) before the first episode runs.
It holds everything that decides what an episode does, so that ``--resume``
can refuse to mix the episodes of two experiments in one table:

======================  ====================================================================
field                   value
======================  ====================================================================
``format``              the manifest's format version (:data:`FORMAT_VERSION`)
``tool``                ``"evaluate"``
``created``             when the run was started (UTC, ISO 8601); ``updated`` when
                        ``--resume`` last grew the seeds
``env_id``              the env id (``--env``)
``opponent``            the opponent (``--opponent``): greedy, none or a policy spec as given
``opponent_model_files`` the opponent policy's model files (``ppo:``, ``rllib:``) with their
                        ``path`` and ``sha256``, as for ``policies``; empty for the scripted
                        opponents and the scripted policies (absent in older manifests)
``config_file``         the ``--config`` file as given, or null (not compared: its content is)
``env_config``          ``overrides``: the config overrides passed to the env (the
                        ``--config`` file's mapping with ``opponent`` set);
                        ``overrides_sha256``: SHA-256 of their canonical JSON (sorted
                        keys, no spaces); ``resolved_sha256``: the same of the whole
                        resolved config (the env's defaults under the overrides)
``policies``            one entry per ``--policies`` item, in order: ``spec`` as given,
                        ``label`` (its name in the tables), ``model_files``: for model
                        policies (``ppo:``, ``rllib:``) each file's absolute ``path`` and
                        ``sha256``; empty for greedy, heuristic and random
``seeds``               ``first`` (``--seed``), ``episodes`` (``--episodes``) and ``last``
``versions``            ``eurobot_gym.provenance.versions()``: Python, machine, packages
``code_fingerprint``    ``eurobot_gym.provenance.code_fingerprint()``: the sources of
                        nav_core, eurobot_gym and policies
======================  ====================================================================

Resume rules (:func:`check_resume`). A resumed run must match the manifest
in every field that changes an episode: env id, opponent (and its model files' hashes), env config
(overrides and resolved), the policies (labels, in order) and their model
files' hashes, the first seed, the package versions and the code
fingerprint; the first field that differs is refused in one line naming the
field and both values. ``--episodes`` may grow (the manifest is updated to
the longer range and only the new seeds run) but not shrink. Everything that
does not change an episode may change freely: ``--workers``, ``--video``,
``--bootstrap``, ``--no-progress``, ``--backend``, ``--address``, the spelling
of a model path (``ppo:models/x.zip`` or its absolute path: the hash is
compared) and the ``--config`` file's name (its content is compared).

The code fingerprint is strict: any edit of a source file of nav_core,
eurobot_gym or policies (a comment included) refuses a resume, since the
fingerprint cannot tell which edits change an episode. It is computed once
per process (the sources as they were when the run started).
"""

from __future__ import annotations

import copy
import functools
import hashlib
import json
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from .results import to_jsonable, write_json_atomic
from .runner import policy_label

__all__ = [
    "FORMAT_VERSION",
    "MANIFEST_NAME",
    "ManifestError",
    "build_manifest",
    "canonical_sha256",
    "check_resume",
    "policy_entry",
    "read_manifest",
    "seed_range",
    "write_manifest",
]

FORMAT_VERSION = 1
MANIFEST_NAME = "manifest.json"


class ManifestError(ValueError):
    """A manifest is missing, unreadable, or does not match the run asked for (a one-line message)."""


def canonical_json(obj: Any) -> str:
    """``obj`` as JSON with sorted keys and no spaces (the form that is hashed)."""
    return json.dumps(to_jsonable(obj), sort_keys=True, separators=(",", ":"), allow_nan=False)


def canonical_sha256(obj: Any) -> str:
    """SHA-256 (hex) of ``canonical_json(obj)``."""
    return hashlib.sha256(canonical_json(obj).encode("utf-8")).hexdigest()


@functools.lru_cache(maxsize=None)
def _code_fingerprint() -> str:
    # once per process: the code this process runs is the code loaded at its start
    from eurobot_gym.provenance import code_fingerprint

    return code_fingerprint()


def policy_entry(spec: str) -> dict[str, Any]:
    """A policy's manifest entry: the spec as given, its label and its model files with their SHA-256."""
    import policies
    from eurobot_gym.provenance import sha256_file

    files = [Path(f) for f in policies.model_files(spec)]
    return {
        "spec": spec,
        "label": policy_label(spec),
        "model_files": [{"path": str(f.resolve()), "sha256": sha256_file(f)} for f in files],
    }


def build_manifest(
    *,
    env_id: str,
    opponent: str,
    overrides: Mapping[str, Any],
    resolved: Mapping[str, Any],
    policy_specs: Sequence[str],
    first_seed: int,
    episodes: int,
    config_file: str | None = None,
) -> dict[str, Any]:
    """The manifest of a run (see the module docstring); model files are hashed here."""
    from eurobot_gym.provenance import versions

    return {
        "format": FORMAT_VERSION,
        "tool": "evaluate",
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "env_id": env_id,
        "opponent": opponent,
        "opponent_model_files": [] if opponent in ("greedy", "none") else policy_entry(opponent)["model_files"],
        "config_file": config_file,
        "env_config": {
            "overrides": to_jsonable(dict(overrides)),
            "overrides_sha256": canonical_sha256(overrides),
            "resolved_sha256": canonical_sha256(resolved),
        },
        "policies": [policy_entry(s) for s in policy_specs],
        "seeds": {"first": int(first_seed), "episodes": int(episodes), "last": int(first_seed) + int(episodes) - 1},
        "versions": versions(),
        "code_fingerprint": _code_fingerprint(),
    }


def seed_range(manifest: Mapping[str, Any]) -> range:
    """The seeds every policy plays: first .. first + episodes - 1."""
    first = manifest["seeds"]["first"]
    return range(first, first + manifest["seeds"]["episodes"])


def write_manifest(folder: Path, manifest: Mapping[str, Any]) -> Path:
    """Write ``<folder>/manifest.json`` atomically."""
    return write_json_atomic(Path(folder) / MANIFEST_NAME, manifest)


# --- reading and checking -----------------------------------------------------

_REQUIRED: tuple[tuple[str, type | tuple[type, ...]], ...] = (
    ("format", int),
    ("env_id", str),
    ("opponent", str),
    ("env_config", dict),
    ("env_config.overrides", dict),
    ("env_config.overrides_sha256", str),
    ("env_config.resolved_sha256", str),
    ("policies", list),
    ("seeds", dict),
    ("seeds.first", int),
    ("seeds.episodes", int),
    ("versions", dict),
    ("code_fingerprint", str),
)


def _get(obj: Mapping[str, Any], dotted: str) -> Any:
    for part in dotted.split("."):
        if not isinstance(obj, Mapping) or part not in obj:
            raise KeyError(dotted)
        obj = obj[part]
    return obj


def read_manifest(path: str | Path) -> dict[str, Any]:
    """The manifest at ``path``; a missing, unreadable or malformed file is a ManifestError saying so."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ManifestError(f"{path} does not exist") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ManifestError(f"{path} cannot be read: {err}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise ManifestError(f"{path} is not valid JSON ({err})") from None
    if not isinstance(data, dict):
        raise ManifestError(f"{path} does not hold a JSON object")
    if isinstance(data.get("format"), int) and data["format"] != FORMAT_VERSION:
        raise ManifestError(f"{path} has format {data['format']}; this evaluate reads format {FORMAT_VERSION}")
    for dotted, kind in _REQUIRED:
        try:
            value = _get(data, dotted)
        except KeyError:
            raise ManifestError(f"{path} is not an evaluate manifest: no field {dotted}") from None
        if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
            raise ManifestError(f"{path}: field {dotted} is {value!r}, not a {getattr(kind, '__name__', kind)}")
    for i, p in enumerate(data["policies"]):
        if not (isinstance(p, dict) and isinstance(p.get("label"), str) and isinstance(p.get("model_files"), list)
                and all(isinstance(f, dict) and isinstance(f.get("sha256"), str) for f in p["model_files"])):
            raise ManifestError(f"{path}: field policies[{i}] is not a policy entry")
    if data["seeds"]["episodes"] < 1:
        raise ManifestError(f"{path}: field seeds.episodes is {data['seeds']['episodes']}, not >= 1")
    return data


def _short(text: str, limit: int = 160) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _hashes(entry: Mapping[str, Any]) -> list[str]:
    return [f["sha256"] for f in entry["model_files"]]


def _describe_hashes(entry: Mapping[str, Any]) -> str:
    files = entry["model_files"]
    if not files:
        return "no model file"
    return ", ".join(f"{Path(f.get('path', '?')).name} sha256 {f['sha256'][:12]}" for f in files)


def _mismatches(old: Mapping[str, Any], new: Mapping[str, Any]):
    """(field, what, old value, new value) of every difference that changes an episode, in a fixed order."""
    if old["env_id"] != new["env_id"]:
        yield "env_id", "env", old["env_id"], new["env_id"]
    if old["opponent"] != new["opponent"]:
        yield "opponent", "opponent", old["opponent"], new["opponent"]
    elif [f["sha256"] for f in old.get("opponent_model_files", [])] != [f["sha256"] for f in
                                                                       new.get("opponent_model_files", [])]:
        yield ("opponent_model_files", f"opponent {old['opponent']} from",
               _describe_hashes({"model_files": old.get("opponent_model_files", [])}),
               _describe_hashes({"model_files": new.get("opponent_model_files", [])}))
    oc, nc = old["env_config"], new["env_config"]
    if oc["overrides_sha256"] != nc["overrides_sha256"]:
        yield ("env_config.overrides", "env config", _short(canonical_json(oc["overrides"])),
               _short(canonical_json(nc["overrides"])))
    if oc["resolved_sha256"] != nc["resolved_sha256"]:
        yield ("env_config.resolved_sha256", "resolved env config (the env's defaults under the overrides) sha256",
               oc["resolved_sha256"][:12], nc["resolved_sha256"][:12])
    old_labels = [p["label"] for p in old["policies"]]
    new_labels = [p["label"] for p in new["policies"]]
    if old_labels != new_labels:
        yield "policies", "policies", " ".join(old_labels), " ".join(new_labels)
    else:
        for op, np_ in zip(old["policies"], new["policies"]):
            if _hashes(op) != _hashes(np_):
                yield (f"policies[{op['label']}].model_files", f"policy {op['label']} from",
                       _describe_hashes(op), _describe_hashes(np_))
    if old["seeds"]["first"] != new["seeds"]["first"]:
        yield "seeds.first", "first seed", old["seeds"]["first"], new["seeds"]["first"]
    if new["seeds"]["episodes"] < old["seeds"]["episodes"]:
        yield "seeds.episodes", "episodes", old["seeds"]["episodes"], new["seeds"]["episodes"]
    ov, nv = old["versions"], new["versions"]
    for name in list(ov) + [k for k in nv if k not in ov]:
        if ov.get(name) != nv.get(name):
            yield f"versions.{name}", f"{name}", ov.get(name, "absent"), nv.get(name, "absent")
    if old["code_fingerprint"] != new["code_fingerprint"]:
        yield ("code_fingerprint", "code fingerprint (nav_core, eurobot_gym, policies)",
               old["code_fingerprint"][:12], new["code_fingerprint"][:12])


def check_resume(old: Mapping[str, Any], new: Mapping[str, Any], where: str | Path) -> dict[str, Any]:
    """The manifest a resumed run keeps: ``old``, with the seeds grown to ``new``'s if it asks for more.

    ``where`` is the output folder (for the message). Any difference that
    changes an episode (see the module docstring) is a ManifestError naming
    the first such field and both values.
    """
    for field, what, was, asked in _mismatches(old, new):
        hint = "; --episodes may grow on --resume, not shrink" if field == "seeds.episodes" else ""
        raise ManifestError(
            f"--resume: {where} was run with {what} {was}, this run asks for {asked} (field {field}){hint}; "
            "use another --out or --overwrite"
        )
    kept = copy.deepcopy(dict(old))
    if new["seeds"]["episodes"] > old["seeds"]["episodes"]:
        first = kept["seeds"]["first"]
        kept["seeds"] = {"first": first, "episodes": new["seeds"]["episodes"],
                         "last": first + new["seeds"]["episodes"] - 1}
        kept["updated"] = new.get("created")
    return kept
