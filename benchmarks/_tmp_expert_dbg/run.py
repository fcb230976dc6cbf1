import sys, os
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.getcwd())
import shim
from stagejax import sim
_orig = sim.build_scene
def build(cfg):
    sc = _orig(cfg); shim.install(sc); return sc
sim.build_scene = build
import importlib.util
spec = importlib.util.spec_from_file_location("bx", os.path.join(os.getcwd(), "benchmarks", "experts.py"))
bx = importlib.util.module_from_spec(spec); spec.loader.exec_module(bx)
bx.main(sys.argv[1:])
