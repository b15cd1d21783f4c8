import os

# Nothing in the tests renders; EGL crashes on machines without a GPU.
os.environ.setdefault("MUJOCO_GL", "disable")

# Under pytest-xdist the workers already fill the cores: one torch thread each (and in the recipe
# runs they start), not one per core each, which oversubscribes them (the suite on 2 cores: 478 s,
# against 674 s oversubscribed and 745 s in one process).
if os.environ.get("PYTEST_XDIST_WORKER"):
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
