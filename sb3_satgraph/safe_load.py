"""Load Stable-Baselines3 model files without unpickling anything (docs/security.md).

An SB3 ``.zip`` holds ``data`` (JSON; the entries JSON cannot hold are cloudpickled and
base64-encoded under ``":serialized:"``), ``policy.pth`` and ``policy.optimizer.pth``
(state dicts) and ``pytorch_variables.pth``. ``PPO.load`` unpickles every cloudpickled
entry, so a crafted file runs any code it likes when it is loaded. Here nothing is
unpickled:

* the policy class must be a plain reference (module and name, read from the pickle's
  opcodes without executing them) to one of :data:`POLICY_CLASSES`, which also fixes the
  algorithm (``PPO`` or ``MaskablePPO``); the rollout buffer class likewise comes from
  :data:`BUFFER_CLASSES`;
* the observation space is rebuilt with
  :func:`~sb3_satgraph.envs.observation.observation_space` from the saved padding (the
  shapes in the readable text of ``data``) and the policy's ``observation_channels`` and
  ``team_column``; the action space is ``Discrete(K)`` (K the move slots, 4 on the
  lattice);
* schedules (``learning_rate``, ``lr_schedule``, ``clip_range``, ...) are rebuilt from
  their readable text as SB3's ``ConstantSchedule`` or ``LinearSchedule``;
* the run-time state SB3 rebuilds when training starts (``_last_obs``,
  ``ep_info_buffer``, ...) is dropped;
* weights load with ``torch.load(weights_only=True)``.

Any other cloudpickled entry is left out when the model is loaded to act; a model loaded
to continue training (:func:`load_for_training`) is refused instead, unless the caller
trusts the file (``trust_pickle=True``, ``--trust-pickle``), which loads it with SB3's
own, unpickling ``load``.
"""

from __future__ import annotations

import base64
import io
import json
import math
import os
import pickletools
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: Policy classes a model may name -> the algorithm that trains it (``"ppo"`` or
#: ``"ppo_mask"``, rl-zoo's names).
POLICY_CLASSES: dict[tuple[str, str], str] = {
    ("sb3_satgraph.policies.policy", "SATGraphPolicy"): "ppo",
    ("sb3_satgraph.policies.policy", "MaskableSATGraphPolicy"): "ppo_mask",
}

#: Rollout buffer classes a model may name.
BUFFER_CLASSES: frozenset[tuple[str, str]] = frozenset(
    {
        ("stable_baselines3.common.buffers", "RolloutBuffer"),
        ("stable_baselines3.common.buffers", "DictRolloutBuffer"),
        ("sb3_contrib.common.maskable.buffers", "MaskableRolloutBuffer"),
        ("sb3_contrib.common.maskable.buffers", "MaskableDictRolloutBuffer"),
        ("sb3_satgraph.training.buffers", "GraphRolloutBuffer"),
        ("sb3_satgraph.training.buffers", "MaskableGraphRolloutBuffer"),
    }
)

#: Entries of ``data`` that only hold run-time state: ``learn`` rebuilds them (it resets
#: the env when ``_last_obs`` is None and starts new episode buffers when they are None).
RUNTIME_STATE = frozenset(
    {
        "_last_obs",
        "_last_episode_starts",
        "_last_original_obs",
        "ep_info_buffer",
        "ep_success_buffer",
    }
)

#: Entries that hold a schedule (or a number).
SCHEDULES = frozenset(
    {"learning_rate", "lr_schedule", "clip_range", "clip_range_vf", "exploration_schedule"}
)

#: Text the trust flag is named by in messages.
TRUST_HINT = (
    "pass --trust-pickle (trust_pickle=True in Python) only if you trust whoever made the file"
)


@dataclass
class SafeModelData:
    """What :func:`read_model_zip` made of a model file, without unpickling.

    Attributes
    ----------
    path : str
        The file, as named in messages.
    algo : str
        ``"ppo"`` or ``"ppo_mask"``.
    data : dict
        The entries of ``data`` to set on the model: the plain JSON ones and those
        rebuilt here.
    params : dict
        ``policy``, ``policy.optimizer``, ... state dicts.
    pytorch_variables : dict or None
        The content of ``pytorch_variables.pth``.
    left_out : list of str
        Cloudpickled entries that could not be rebuilt (besides :data:`RUNTIME_STATE`).
    raw : bytes
        The file's bytes (loading reads the file once, so what is checked is what loads).
    """

    path: str
    algo: str
    data: dict[str, Any]
    params: dict[str, Any]
    pytorch_variables: dict[str, Any] | None
    left_out: list[str] = field(default_factory=list)
    raw: bytes = b""


def _not_a_model(path: str, why: str) -> ValueError:
    return ValueError(f"{path} is not a SATGraph model file ({why})")


def pickled_global(serialized: str) -> tuple[str, str] | None:
    """The ``(module, name)`` a base64 pickle refers to, if that is all it does.

    The pickle's opcodes are decoded (``pickletools.genops``, which executes nothing);
    only a pickle that pushes two strings and looks them up as a global (``STACK_GLOBAL``
    or ``GLOBAL``) and stops is accepted, so no call, no object state and no second
    global can hide in it.

    Parameters
    ----------
    serialized : str
        The ``":serialized:"`` text of an entry of SB3's ``data``.

    Returns
    -------
    tuple of str or None
        The module and the qualified name, or None for any other pickle.
    """
    try:
        raw = base64.b64decode(serialized.encode(), validate=True)
        ops = list(pickletools.genops(raw))
    except Exception:  # noqa: BLE001  a malformed pickle, bad base64: not a reference
        return None
    strings: list[str] = []
    found: tuple[str, str] | None = None
    harmless = {"PROTO", "FRAME", "MEMOIZE", "BINPUT", "LONG_BINPUT", "PUT", "STOP"}
    for op, arg, _ in ops:
        name = op.name
        if name in harmless:
            continue
        if name in ("SHORT_BINUNICODE", "BINUNICODE", "UNICODE", "BINUNICODE8"):
            strings.append(str(arg))
        elif name == "STACK_GLOBAL" and found is None and len(strings) == 2:
            found = (strings[0], strings[1])
        elif name == "GLOBAL" and found is None and not strings:
            module, _, qualname = str(arg).partition(" ")
            found = (module, qualname)
        else:
            return None
    return found


_NUMBER = r"[-+]?(?:\d+\.?\d*(?:[eE][-+]?\d+)?|\.\d+(?:[eE][-+]?\d+)?|inf|nan)"


def _finite(value: Any) -> float | None:
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    return number if math.isfinite(number) else None


def _schedule_from_text(text: str) -> Any | None:
    """A schedule from SB3's or rl-zoo's ``repr`` of one (``ConstantSchedule(val=...)``,
    ``LinearSchedule(start=..., end=..., end_fraction=...)``,
    ``SimpleLinearSchedule(initial_value=...)``), else None."""
    from stable_baselines3.common.utils import ConstantSchedule, FloatSchedule, LinearSchedule

    text = text.strip()
    match = re.fullmatch(r"FloatSchedule\((.*)\)", text)
    if match:
        inner = _schedule_from_text(match.group(1))
        return None if inner is None else FloatSchedule(inner)
    match = re.fullmatch(rf"ConstantSchedule\(val=({_NUMBER})\)", text)
    if match and _finite(match.group(1)) is not None:
        return ConstantSchedule(float(match.group(1)))
    match = re.fullmatch(
        rf"LinearSchedule\(start=({_NUMBER}), end=({_NUMBER}), end_fraction=({_NUMBER})\)", text
    )
    if match and all(_finite(g) is not None for g in match.groups()):
        start, end, fraction = (float(g) for g in match.groups())
        return LinearSchedule(start, end, fraction) if fraction > 0 else None
    match = re.fullmatch(rf"SimpleLinearSchedule\(initial_value=({_NUMBER})\)", text)
    if match and _finite(match.group(1)) is not None:
        # rl-zoo's linear decay to zero is SB3's LinearSchedule over the whole run.
        return LinearSchedule(float(match.group(1)), 0.0, 1.0)
    return None


def _schedule(item: dict[str, Any]) -> Any | None:
    """A schedule entry of ``data`` rebuilt from its readable fields, else None."""
    from stable_baselines3.common.utils import ConstantSchedule, FloatSchedule, LinearSchedule

    kind = str(item.get(":type:", ""))
    if kind.endswith(".FloatSchedule'>") and isinstance(item.get("value_schedule"), str):
        inner = _schedule_from_text(item["value_schedule"])
        return None if inner is None else FloatSchedule(inner)
    if kind.endswith(".ConstantSchedule'>") and _finite(item.get("val")) is not None:
        return ConstantSchedule(float(item["val"]))
    if kind.endswith(".LinearSchedule'>"):
        values = [_finite(item.get(k)) for k in ("start", "end", "end_fraction")]
        if all(v is not None for v in values) and values[2] > 0:
            return LinearSchedule(*values)
    if kind.endswith(".SimpleLinearSchedule'>") and _finite(item.get("initial_value")) is not None:
        return LinearSchedule(float(item["initial_value"]), 0.0, 1.0)
    return None


_BOX = re.compile(r"'(\w+)': Box\(.*?\((\d+(?:, \d+)*),?\), (\w+)\)", re.S)


def _space_shapes(item: dict[str, Any]) -> dict[str, tuple[int, ...]]:
    """Key -> shape of the Boxes in the readable text of a saved ``Dict`` space."""
    text = item.get("spaces")
    if not isinstance(text, str):
        return {}
    # numpy elides long bounds ("..."), but each Box's repr ends with its shape and dtype.
    return {key: tuple(int(n) for n in shape.split(", ")) for key, shape, _ in _BOX.findall(text)}


def _observation_space(item: dict[str, Any], policy_kwargs: dict[str, Any], path: str) -> Any:
    """The observation space of a SATGraph model, rebuilt from its saved settings."""
    from sb3_satgraph.envs.observation import (
        MAX_PADDED_EDGES,
        MAX_PADDED_NODES,
        feature_columns,
        observation_space,
        parse_channels,
    )
    from sb3_satgraph.world.graph import MAX_DEGREE

    if not str(item.get(":type:", "")).endswith("gymnasium.spaces.dict.Dict'>"):
        raise _not_a_model(path, "its observation space is not a Dict of a SATGraph env")
    shapes = _space_shapes(item)
    try:
        (max_nodes,), (max_edges,) = shapes["node_mask"], shapes["edge_mask"]
        x_shape = shapes["x"]
        channels = parse_channels(policy_kwargs.get("observation_channels"))
    except (KeyError, ValueError):
        raise _not_a_model(path, "its observation space is not a SATGraph env's") from None
    team_column = bool(policy_kwargs.get("team_column", False))
    width = len(feature_columns(channels, team_column))
    slots = shapes.get("neighbors", (4,))
    if len(slots) != 1 or not 1 <= slots[0] <= MAX_DEGREE or shapes.get("action_mask") != slots:
        raise _not_a_model(
            path, f"its neighbors {slots} are not (K,) move slots, K in [1, {MAX_DEGREE}]"
        )
    if (
        not 1 <= max_nodes <= MAX_PADDED_NODES
        or not 1 <= max_edges <= MAX_PADDED_EDGES
        or x_shape != (max_nodes, width)
    ):
        raise _not_a_model(
            path,
            f"its observation x {x_shape} does not match {max_nodes} nodes of {width} "
            "columns of its policy's channels",
        )
    return observation_space(max_nodes, max_edges, channels, team_column, slots[0])


def _read_zip(path: str, raw: bytes) -> tuple[dict[str, Any], dict[str, Any], Any]:
    """``data`` (as JSON) and the ``.pth`` files of a model zip's bytes."""
    import torch as th

    try:
        with zipfile.ZipFile(io.BytesIO(raw)) as archive:
            names = archive.namelist()
            if "data" not in names or "policy.pth" not in names:
                raise _not_a_model(path, "an SB3 model zip holds data and policy.pth")
            data = json.loads(archive.read("data").decode())
            params, variables = {}, None
            for name in names:
                if os.path.splitext(name)[1] != ".pth":
                    continue
                with archive.open(name) as f:
                    # weights_only: tensors and plain containers only, never arbitrary objects.
                    value = th.load(io.BytesIO(f.read()), map_location="cpu", weights_only=True)
                if name in ("pytorch_variables.pth", "tensors.pth"):
                    variables = value
                else:
                    params[os.path.splitext(name)[0]] = value
    except ValueError:
        raise
    except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, UnicodeError) as error:
        raise _not_a_model(path, f"not a readable zip: {error}") from None
    except Exception as error:  # noqa: BLE001  torch's UnpicklingError, a truncated member
        first = str(error).strip().splitlines()
        raise _not_a_model(
            path, f"{type(error).__name__}: {first[0] if first else 'unreadable'}"
        ) from None
    if not isinstance(data, dict):
        raise _not_a_model(path, "its data is not a JSON object")
    return data, params, variables


def read_model_zip(path: str | os.PathLike[str]) -> SafeModelData:
    """Read a model file and rebuild its ``data`` without unpickling (module docstring).

    Parameters
    ----------
    path : str or os.PathLike
        An SB3 ``.zip`` of a SATGraph policy.

    Returns
    -------
    SafeModelData
        What the file holds, ready for :func:`build_model`.

    Raises
    ------
    ValueError
        If the file cannot be read, is not an SB3 zip, names a policy class outside
        :data:`POLICY_CLASSES`, or its spaces are not a SATGraph env's; one line naming
        the file.
    """
    name = os.fspath(path)
    try:
        raw = Path(name).read_bytes()
    except OSError as error:
        raise ValueError(f"cannot read the model {name} ({error.strerror or error})") from None
    data_json, params, variables = _read_zip(name, raw)
    policy_kwargs = data_json.get("policy_kwargs", {})
    if not isinstance(policy_kwargs, dict) or ":serialized:" in policy_kwargs:
        raise _not_a_model(name, "its policy_kwargs are not plain JSON")
    policy_item = data_json.get("policy_class")
    ref = (
        pickled_global(policy_item.get(":serialized:", ""))
        if isinstance(policy_item, dict)
        else None
    )
    if ref not in POLICY_CLASSES:
        shown = ".".join(ref) if ref else "not a plain class reference"
        allowed = ", ".join(n for _, n in POLICY_CLASSES)
        raise _not_a_model(name, f"its policy class is {shown}; allowed: {allowed}")
    algo = POLICY_CLASSES[ref]
    from sb3_satgraph.policies import MaskableSATGraphPolicy, SATGraphPolicy

    data: dict[str, Any] = {}
    left_out: list[str] = []
    for key, item in data_json.items():
        if not (isinstance(item, dict) and ":serialized:" in item):
            data[key] = item  # plain JSON: numbers, strings, lists, None
        elif key == "policy_class":
            data[key] = MaskableSATGraphPolicy if algo == "ppo_mask" else SATGraphPolicy
        elif key == "observation_space":
            data[key] = _observation_space(item, policy_kwargs, name)
        elif key == "action_space":
            from gymnasium import spaces

            from sb3_satgraph.world.graph import MAX_DEGREE

            slots = str(item.get("n"))
            if not str(item.get(":type:", "")).endswith("discrete.Discrete'>") or not (
                slots.isdigit() and 1 <= int(slots) <= MAX_DEGREE
            ):
                raise _not_a_model(
                    name, f"its action space is not Discrete(K), K in [1, {MAX_DEGREE}]"
                )
            data[key] = spaces.Discrete(int(slots))
        elif key in RUNTIME_STATE:
            data[key] = None
        elif key in SCHEDULES:
            schedule = _schedule(item)
            if schedule is None:
                left_out.append(key)
            else:
                data[key] = schedule
        elif key == "rollout_buffer_class":
            buffer_ref = pickled_global(item[":serialized:"])
            if buffer_ref in BUFFER_CLASSES:
                import importlib

                data[key] = getattr(importlib.import_module(buffer_ref[0]), buffer_ref[1])
            else:
                left_out.append(key)
        else:
            left_out.append(key)
    for key in ("observation_space", "action_space"):
        if key not in data:
            raise _not_a_model(name, f"its data has no {key}")
    if "policy" not in params or not isinstance(params["policy"], dict):
        raise _not_a_model(name, "policy.pth holds no state dict")
    return SafeModelData(name, algo, data, params, variables, left_out, raw)


def algorithm_class(algo: str) -> type:
    """``PPO`` for ``"ppo"``, ``MaskablePPO`` for ``"ppo_mask"``."""
    if algo == "ppo_mask":
        from sb3_contrib import MaskablePPO

        return MaskablePPO
    from stable_baselines3 import PPO

    return PPO


def build_model(
    safe: SafeModelData,
    env: Any = None,
    device: str = "cpu",
    algo_class: type | None = None,
    **kwargs: Any,
) -> Any:
    """The SB3 model of :func:`read_model_zip`'s result: SB3's ``load`` without its
    unpickling (``stable_baselines3.common.base_class.BaseAlgorithm.load``, step by step).

    Parameters
    ----------
    safe : SafeModelData
        The file's rebuilt content.
    env : gymnasium.Env or VecEnv, optional
        An env to train on (its spaces must equal the model's).
    device : str
        Torch device.
    algo_class : type, optional
        The algorithm (default: the one the policy class implies); it must be that one.
    **kwargs
        Attributes to set on the model, as for SB3's ``load`` (rl-zoo passes the
        hyperparameters of the config this way).

    Raises
    ------
    ValueError
        If the weights do not fit the policy the file describes, or the env's spaces differ.
    """
    from stable_baselines3.common.utils import check_for_correct_spaces, get_device

    expected = algorithm_class(safe.algo)
    if algo_class is not None and not issubclass(algo_class, expected):
        raise ValueError(
            f"{safe.path} holds a {expected.__name__} model (its policy class), not a "
            f"{algo_class.__name__} one"
        )
    cls = algo_class or expected
    data = dict(safe.data)
    data["policy_kwargs"] = dict(data.get("policy_kwargs") or {})
    data["policy_kwargs"].pop("device", None)
    if "policy_kwargs" in kwargs and kwargs["policy_kwargs"] != data["policy_kwargs"]:
        raise ValueError(
            f"policy_kwargs {kwargs['policy_kwargs']} differ from those of {safe.path}: "
            f"{data['policy_kwargs']}"
        )
    device = get_device(device)
    if env is not None:
        env = cls._wrap_env(env, data.get("verbose", 0))
        try:
            check_for_correct_spaces(env, data["observation_space"], data["action_space"])
        except ValueError as error:
            raise ValueError(f"{safe.path}: {error}") from None
        data["_last_obs"] = None
        data["n_envs"] = env.num_envs
    model = cls(policy=data["policy_class"], env=env, device=device, _init_setup_model=False)
    model.__dict__.update(data)
    model.__dict__.update(kwargs)
    try:
        model._setup_model()
        model.set_parameters(safe.params, exact_match=True, device=device)
    except (RuntimeError, ValueError, KeyError, TypeError) as error:
        first = str(error).strip().splitlines()
        raise _not_a_model(
            safe.path,
            "its weights do not fit the policy it describes: "
            + (first[0][:200] if first else type(error).__name__),
        ) from None
    if safe.pytorch_variables:
        from stable_baselines3.common.save_util import recursive_setattr

        for name, value in safe.pytorch_variables.items():
            if value is not None:
                recursive_setattr(model, f"{name}.data", value.data)
    if model.use_sde:
        model.policy.reset_noise()
    return model


def safe_load(
    path: str | os.PathLike[str], device: str = "cpu", env: Any = None, **kwargs: Any
) -> Any:
    """Load a SATGraph model to act or evaluate, unpickling nothing.

    Cloudpickled entries that cannot be rebuilt are left out (they only matter for
    training).

    Parameters
    ----------
    path : str or os.PathLike
        The model's ``.zip``.
    device : str
        Torch device of the policy.
    env : optional
        An env for the model (not needed to act with ``predict`` / ``predict_graph``).
    **kwargs
        Attributes set on the model, as for SB3's ``load``.

    Returns
    -------
    stable_baselines3.PPO or sb3_contrib.MaskablePPO

    Raises
    ------
    ValueError
        One line naming the file, if it is not a SATGraph model.
    """
    return build_model(read_model_zip(path), env=env, device=device, **kwargs)


def load_for_training(
    algo_class: type,
    path: str | os.PathLike[str],
    trust_pickle: bool = False,
    env: Any = None,
    device: str = "auto",
    **kwargs: Any,
) -> Any:
    """Load a model to continue training it (``satgraph-train -i`` / ``--resume``).

    Without ``trust_pickle`` the file is loaded as by :func:`safe_load` and refused if
    any cloudpickled entry could not be rebuilt (training would run without it); with
    ``trust_pickle`` it is SB3's own ``algo_class.load``, which unpickles.

    Raises
    ------
    ValueError
        For a file that needs unpickling, naming the entries and the trust flag.
    """
    if trust_pickle:
        return algo_class.load(path, env=env, device=device, **kwargs)
    safe = read_model_zip(path)
    if safe.left_out:
        raise ValueError(
            f"{safe.path} needs unpickling to continue training (its "
            f"{', '.join(safe.left_out)} cannot be read safely); {TRUST_HINT}"
        )
    return build_model(safe, env=env, device=device, algo_class=algo_class, **kwargs)


def _yaml_loader() -> type:
    """``yaml.SafeLoader`` that also reads rl-zoo's ``OrderedDict`` tag.

    rl-zoo writes a run's ``args.yml`` and ``config.yml`` with ``yaml.dump`` of an
    ``OrderedDict``, which PyYAML tags ``!!python/object/apply:collections.OrderedDict``;
    that tag is the only reason rl-zoo reads them with ``yaml.UnsafeLoader``. This loader
    builds that one tag as an ``OrderedDict`` of its pairs and refuses every other
    ``python/...`` tag, as ``safe_load`` does.
    """
    import collections

    import yaml

    class ZooSafeLoader(yaml.SafeLoader):
        pass

    def ordered_dict(loader: yaml.SafeLoader, node: yaml.Node) -> collections.OrderedDict:
        if not isinstance(node, yaml.SequenceNode) or len(node.value) != 1:
            raise yaml.constructor.ConstructorError(
                None, None, "OrderedDict: expected one list of pairs", node.start_mark
            )
        pairs = loader.construct_sequence(node.value[0], deep=True)
        if not all(isinstance(p, list) and len(p) == 2 for p in pairs):
            raise yaml.constructor.ConstructorError(
                None, None, "OrderedDict: expected [key, value] pairs", node.start_mark
            )
        return collections.OrderedDict((k, v) for k, v in pairs)

    ZooSafeLoader.add_constructor(
        "tag:yaml.org,2002:python/object/apply:collections.OrderedDict", ordered_dict
    )
    return ZooSafeLoader


def load_yaml(stream: Any) -> Any:
    """Read YAML without constructing arbitrary Python objects (:func:`_yaml_loader`).

    Parameters
    ----------
    stream : str or file
        YAML text or an open file.

    Returns
    -------
    Any
        The plain data (dicts, lists, strings, numbers; rl-zoo's ``OrderedDict``).
    """
    import yaml

    return yaml.load(stream, Loader=_yaml_loader())  # noqa: S506  (a SafeLoader subclass)


class _SafeYaml:
    """Stands for the ``yaml`` module inside rl-zoo: ``load`` is :func:`load_yaml`
    whatever ``Loader`` rl-zoo asks for; everything else is PyYAML's."""

    UnsafeLoader = property(lambda self: _yaml_loader())

    def __getattr__(self, name: str) -> Any:
        import yaml

        return getattr(yaml, name)

    @staticmethod
    def load(stream: Any, Loader: Any = None) -> Any:  # noqa: N803  (PyYAML's name)
        return load_yaml(stream)


def use_safe_yaml_in_zoo() -> None:
    """Make rl-zoo read its YAML (``args.yml``, ``config.yml`` of a run) safely.

    rl-zoo 2.x reads those files with ``yaml.load(f, Loader=yaml.UnsafeLoader)`` in
    ``rl_zoo3.utils`` (``get_saved_hyperparams``, ``get_trained_models``),
    ``rl_zoo3.enjoy``, ``rl_zoo3.record_video`` and ``rl_zoo3.push_to_hub``; a crafted
    run folder would then run code. Their ``yaml`` name is pointed at :class:`_SafeYaml`
    (idempotent). Its hyperparameter configs it already reads with ``yaml.safe_load``.
    """
    import importlib

    shim = _SafeYaml()
    for name in ("utils", "enjoy", "record_video", "push_to_hub", "exp_manager"):
        try:
            module = importlib.import_module(f"rl_zoo3.{name}")
        except ImportError:  # an optional dependency of that module is missing
            continue
        if getattr(module, "yaml", None) is not None:
            module.yaml = shim


def refuse_pickle_file(path: str | os.PathLike[str], trust_pickle: bool, what: str) -> None:
    """Refuse a pickle file (``vecnormalize.pkl``, ``replay_buffer.pkl``) unless trusted.

    Raises
    ------
    ValueError
        If ``path`` exists and ``trust_pickle`` is false.
    """
    if not trust_pickle and os.path.exists(path):
        raise ValueError(
            f"{path} is a pickle ({what}), which can run code when loaded; {TRUST_HINT}"
        )


__all__ = [
    "BUFFER_CLASSES",
    "POLICY_CLASSES",
    "SafeModelData",
    "algorithm_class",
    "build_model",
    "load_for_training",
    "load_yaml",
    "pickled_global",
    "read_model_zip",
    "refuse_pickle_file",
    "safe_load",
    "use_safe_yaml_in_zoo",
]
