"""FoldSmooth: detect folds on simulated cloth, smooth them selectively, resolve body collisions.

This file is the table of contents: it lists the Blender-side modules and registers them in
order. The numeric work lives in ``core/`` (numpy only); the modules listed here are the glue.
"""

bl_info = {
    "name": "FoldSmooth",
    "author": "FoldSmooth developers",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "Properties > Physics > FoldSmooth",
    "description": "Detect and smooth cloth folds after simulation, with collision resolution",
    "category": "Physics",
}

from . import handlers, ops_bake, ops_layers, props, ui

#: Blender-side modules, registered in this order and unregistered in reverse.
_MODULES = (props, ops_layers, ops_bake, ui, handlers)


def register():
    for module in _MODULES:
        module.register()


def unregister():
    for module in reversed(_MODULES):
        module.unregister()
