"""Why a run cannot compile its team kernel ahead, on the core that idles while its first levels step on one
thread (Taichi 1.7.4, CPU backend): two facts, each measured on a kernel of N unrolled steps.

1. Another process: a process reads the offline cache's index once, at its first kernel compile, so a kernel that
   another process puts in the cache after that is compiled again.  Printed: the kernel's first launch in a process
   that compiled a small kernel, then waited while a second process compiled the big one and exited ("after"),
   against a process that starts with the big one in the cache ("warm") and one with an empty cache ("cold").
2. Another thread: ``Program.compile_kernel`` holds the GIL, so a thread that compiles the big kernel stops the
   calling thread's launches for the whole compile.  Printed: the longest pause between two launches of a small
   kernel while a second thread compiles the big one, against the compile's own time.

    python benchmarks/experiments/compile_ahead.py [N]     # N = 400: about 1 s of compile on the 2-core VM
"""
import os
import subprocess
import sys
import tempfile
import threading
import time


def kernels(n):
    import taichi as ti
    a = ti.field(ti.f32, 4096)

    @ti.kernel
    def small(k: ti.i32):
        for i in range(16):
            a[i] += k

    @ti.kernel
    def big():
        for i in range(4096):
            s = a[i]
            for k in ti.static(range(n)):
                s = ti.sin(s * 1.0001 + k) + ti.sqrt(ti.abs(s) + k)
            a[i] = s
    return small, big


def worker(role, n, cache, wait):
    import taichi as ti
    ti.init(arch=ti.cpu, offline_cache=True, offline_cache_file_path=cache, cpu_max_num_threads=2,
            unrolling_limit=0, log_level=ti.WARN)
    small, big = kernels(n)
    if role == "first":
        small(1)                # this process's first compile: it reads the cache's index now
        time.sleep(wait)        # meanwhile another process compiles big into the cache
    t = time.perf_counter()
    big()
    ti.sync()
    print(f"{time.perf_counter() - t:.3f}")


def launch(args):
    out = subprocess.run([sys.executable, __file__, "--worker", *map(str, args)], capture_output=True, text=True,
                         env={**os.environ, "CI": "1"})
    return float(out.stdout.split()[-1])


def threads(n):
    import taichi as ti
    ti.init(arch=ti.cpu, offline_cache=False, cpu_max_num_threads=2, unrolling_limit=0, log_level=ti.WARN)
    small, big = kernels(n)
    small(1)
    spent = {}

    def compile_big():
        kernel = big._primal
        key = kernel.ensure_compiled()          # the AST transform (Python: it lets the other thread run)
        prog = ti.lang.impl.get_runtime().prog
        t = time.perf_counter()
        prog.compile_kernel(prog.config(), prog.get_device_caps(), kernel.compiled_kernels[key])
        spent["compile"] = time.perf_counter() - t
    th = threading.Thread(target=compile_big)
    stamps = [time.perf_counter()]
    th.start()
    while th.is_alive():
        small(1)
        stamps.append(time.perf_counter())
    gap = max(b - a for a, b in zip(stamps, stamps[1:]))
    print(f"another thread: compile {spent['compile']:.3f} s; longest pause of this thread's launches {gap:.3f} s "
          f"({len(stamps) - 1} launches meanwhile)")


def main():
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 400
    with tempfile.TemporaryDirectory() as cache:
        cold = launch(["cold", n, cache, 0])
        warm = launch(["warm", n, cache, 0])
    with tempfile.TemporaryDirectory() as cache:
        first = subprocess.Popen([sys.executable, __file__, "--worker", "first", str(n), cache, "8"],
                                 stdout=subprocess.PIPE, text=True, env={**os.environ, "CI": "1"})
        time.sleep(3)           # the first process has compiled its small kernel and sleeps
        launch(["second", n, cache, 0])
        after = float(first.communicate()[0].split()[-1])
    print(f"another process: big's first launch cold {cold:.3f} s, warm {warm:.3f} s, after another process "
          f"cached it {after:.3f} s")
    out = subprocess.run([sys.executable, __file__, "--threads", str(n)], capture_output=True, text=True,
                         env={**os.environ, "CI": "1"})
    print(out.stdout.strip() or out.stderr[-500:])


if __name__ == "__main__":
    if sys.argv[1:2] == ["--worker"]:
        worker(sys.argv[2], int(sys.argv[3]), sys.argv[4], float(sys.argv[5]))
    elif sys.argv[1:2] == ["--threads"]:
        threads(int(sys.argv[2]))
    else:
        main()
