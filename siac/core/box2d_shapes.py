"""Stop pybox2d leaking every shape handed to a fixture definition.

pybox2d 2.3's ``b2FixtureDef.shape`` setter takes ownership of the shape away from its Python object (SWIG
``DISOWN``), but the C++ fixture definition never deletes it, so every shape ever given to a definition
stays allocated. Gymnasium's LunarLander builds its lander, its legs and ten edges of terrain that way at
every reset: about 1.6 KiB per reset that nothing frees (pybox2d/pybox2d#121, openai/gym#1882), which is a
leak of 0.2 to 1.6 MiB per 100,000 samplings in a long run (docs/reliability.md, "Soak").

:func:`own_fixture_shapes` replaces the setter with one that hands a shape that Python owned back to its
Python object, and keeps that object alive for as long as the definition's, so the shape is freed once
neither is left. That is safe because Box2D copies the shape into every fixture it creates from a definition
(``b2Fixture::Create`` clones it) and reads a definition's shape only while the definition exists. A shape
Python did not own (one read from an existing fixture, for example) is left as it was: Box2D owns it.
The physics is unchanged: the same seeds and actions give the same trajectories (tests/core/test_box2d_shapes.py).

:func:`siac.core.envs.make_env` calls it for every environment it builds, and the agent context for an
environment instance it is given; it does nothing until Box2D has been imported, and nothing when the
environment variable ``SIAC_BOX2D_SHAPE_FIX`` is ``0``.
"""

from __future__ import annotations

import os
import sys
from typing import Any

DISABLE_VARIABLE = "SIAC_BOX2D_SHAPE_FIX"
"""Set to 0 to leave pybox2d's fixture definitions as they are."""
_KEEP_ATTRIBUTE = "_siac_shape"
_MARK = "_siac_owns_fixture_shapes"


def own_fixture_shapes() -> bool:
    """Make ``Box2D.b2FixtureDef``'s shapes freed with their definitions, once per process.

    Returns:
        Whether the setter is now in place: False when Box2D has not been imported yet (call it again after
        the import) or the fix is turned off with ``SIAC_BOX2D_SHAPE_FIX=0``.
    """
    if os.environ.get(DISABLE_VARIABLE) == "0":
        return False
    box2d = sys.modules.get("Box2D")
    if box2d is None:
        return False
    fixture_def = box2d.b2FixtureDef
    if getattr(fixture_def, _MARK, False):
        return True
    swig_shape = fixture_def.shape

    def set_shape(definition: Any, shape: Any) -> None:
        owned = shape is not None and bool(shape.thisown)
        swig_shape.fset(definition, shape)
        if owned:
            shape.thisown = True
        setattr(definition, _KEEP_ATTRIBUTE, shape)

    fixture_def.shape = property(swig_shape.fget, set_shape, doc=swig_shape.__doc__)
    setattr(fixture_def, _MARK, True)
    return True
