"""The machine: CPU cores claimed across processes and placement (cores.py, placement.py), memory
checked before allocating (memory.py), and JAX's persistent compilation cache (compile_cache.py)."""
