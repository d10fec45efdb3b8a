"""Shape limits of request bodies, checked before a model copies or validates them.

A JSON body of the allowed size (``max_body_bytes``) can still hold 100 000 empty objects;
validating each costs the event loop seconds. :func:`check_scene_shape` walks an inline
scene and stops at the first list, mapping or depth over its documented limit, so the
answer is a 422 after at most ``MAX_NODES`` steps (config/scenes/README.md: "Up to 62
defects per scene").
"""

from __future__ import annotations

from typing import Any

__all__ = ["MAX_DEPTH", "MAX_LIST", "MAX_NODES", "MAX_SCENE_DEFECTS", "check_scene_shape"]

#: Defects per inline scene (config/scenes/README.md).
MAX_SCENE_DEFECTS = 62
#: Any other list in a scene (features, darkfield sources, vectors): the simulator's cap.
MAX_LIST = 64
#: Keys of one mapping.
MAX_KEYS = 64
#: Nesting of mappings and lists.
MAX_DEPTH = 8
#: Values in the whole scene.
MAX_NODES = 8192


def check_scene_shape(scene: dict[str, Any]) -> None:
    """Raise ``ValueError`` naming the first limit ``scene`` exceeds (no copy, O(limit))."""
    defects = scene.get("defects")
    if isinstance(defects, list) and len(defects) > MAX_SCENE_DEFECTS:
        raise ValueError(f"scene.defects has {len(defects)} items; at most "
                         f"{MAX_SCENE_DEFECTS} defects per scene")
    budget = MAX_NODES
    stack: list[tuple[Any, str, int]] = [(scene, "scene", 0)]
    while stack:
        value, where, depth = stack.pop()
        budget -= 1
        if budget < 0:
            raise ValueError(f"scene has more than {MAX_NODES} values")
        if isinstance(value, dict):
            if depth >= MAX_DEPTH:
                raise ValueError(f"{where} nests deeper than {MAX_DEPTH} levels")
            if len(value) > MAX_KEYS:
                raise ValueError(f"{where} has {len(value)} keys; at most {MAX_KEYS}")
            stack.extend((v, f"{where}.{k}", depth + 1) for k, v in value.items())
        elif isinstance(value, list):
            if depth >= MAX_DEPTH:
                raise ValueError(f"{where} nests deeper than {MAX_DEPTH} levels")
            if len(value) > MAX_LIST:
                raise ValueError(f"{where} has {len(value)} items; at most {MAX_LIST}")
            stack.extend((v, f"{where}[{i}]", depth + 1) for i, v in enumerate(value))
