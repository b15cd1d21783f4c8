# The theory stays as it was trained (the paper's setting).
name: none
