"""The official Live2D Cubism Core (ctypes binding) and renderer (offscreen, through live2d-py)."""
