"""FoldSmooth's numeric core: numpy in, numpy out, no ``bpy`` (testable without Blender)."""
