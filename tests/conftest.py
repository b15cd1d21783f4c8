import os

# Nothing in the tests renders; EGL crashes on machines without a GPU.
os.environ.setdefault("MUJOCO_GL", "disable")
