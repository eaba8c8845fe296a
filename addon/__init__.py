"""Everything that touches bpy, except the operator classes (in ``operators/``).

:func:`register` and :func:`unregister` mirror each other exactly: properties, then operators,
then panels; undone in the reverse order.
"""


def register():
    from .. import operators
    from . import panels, properties
    properties.register()
    operators.register()
    panels.register()


def unregister():
    from .. import operators
    from . import panels, properties
    panels.unregister()
    operators.unregister()
    properties.unregister()
