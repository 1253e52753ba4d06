"""placeholder"""
def add_arguments(p): pass
def run_from_args(a): return 0
