"""``python -m kneebrace.kernel``: compile or load the kernel; print where it is cached."""

from __future__ import annotations

from kneebrace.control.inverse_plant import identify_inverse_plant
from kneebrace.kernel._jit import CACHE_DIR
from kneebrace.kernel.pack import LoopModel
from kneebrace.kernel.warm import compile_kernel
from kneebrace.model import default_plant


def main() -> int:
    plant, geometry = default_plant()
    tables = identify_inverse_plant(plant, flexion_deg=(30.0,))
    seconds = compile_kernel(LoopModel(plant=plant, geometry=geometry, tables=tables))
    where = "not cached (no writable cache directory)" if CACHE_DIR is None else str(CACHE_DIR)
    print(f"kneebrace kernel ready in {seconds:.1f} s; machine code: {where}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
