"""How many blocks of one Taichi CPU parallel loop run at once (the team step loop needs all of them at once).

A range-for of T x 512 iterations, Taichi 1.7.4, cpu_max_num_threads = T: the first iteration of each 512 arrives
at a counter and spins until all T have arrived (at most 1e8 polls).  Prints each block's polls: a block that
waited the whole 1e8 never saw the others arrive.  On the 2-core machine here: T = 2 -> [4882, 0] (both at
once); T = 3 -> [99031365, 100000000, 0] and T = 4 -> [1e8, 1e8, 3598554, 0]: two blocks at a time, one worker
per logical CPU, whatever cpu_max_num_threads says.  Hence runtime.init caps the threads at the cores.

    python benchmarks/experiments/taichi_pool_workers.py 3
"""
import sys

import taichi as ti

T = int(sys.argv[1]) if len(sys.argv) > 1 else 3
B = 512
ti.init(arch=ti.cpu, cpu_max_num_threads=T, log_level=ti.WARN)
cnt = ti.field(ti.i32, ())
res = ti.field(ti.i64, 64)


@ti.kernel
def probe():
    for i in range(T * B):
        if i % B == 0:
            ti.atomic_add(cnt[None], 1)
            polls = ti.i64(0)
            while ti.atomic_add(cnt[None], 0) < T and polls < 100000000:
                polls += 1
            res[i // B] = polls


probe()
print(f"threads {T}: polls of each block {res.to_numpy()[:T].tolist()}")
