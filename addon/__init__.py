"""Everything that touches bpy, except the operator classes (in ``operators/``).

:func:`register` and :func:`unregister` mirror each other exactly: preferences, properties,
operators, then panels; undone in the reverse order.
"""


def register():
    from .. import operators
    from . import panels, preferences, properties
    preferences.register()
    properties.register()
    operators.register()
    panels.register()


def unregister():
    from .. import operators
    from . import panels, preferences, properties
    panels.unregister()
    operators.unregister()
    properties.unregister()
    preferences.unregister()
