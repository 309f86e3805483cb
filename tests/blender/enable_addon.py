"""Run by ``blender -b FILE -P enable_addon.py ...``: enables the legacy add-on once the file is
open, as a farm's job script does (``tests/test_addon_sweep13b.py``)."""

import addon_utils

assert addon_utils.enable("foldsmooth_addon", default_set=False) is not None
