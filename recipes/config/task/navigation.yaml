# Keyword arguments of envs.navigation.reach; empty means the defaults (DESIGN section 6).
{}
