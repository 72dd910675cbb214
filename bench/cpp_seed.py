"""The seed lesson's C++ loop (its section 10) without its I/O, generated, compiled with
``c++ -O2`` and timed, as the native baseline of ``kernel_ns_per_step``.

The program below is written for the bench following the seed's algorithm (not copied from
it): the same plant, reference model, gradient law with leakage, dead zone and box
projection, EWMA monitors, Gramian eigenvalue, score, persistence/hysteresis/dwell
supervisor with soft reset and freeze, and the same exogenous signals computed in the loop
(three sines per step and a mt19937 normal deviate for the noise). Its CSV rows and console
lines are left out; so that the compiler cannot drop the loop, every step folds its
outputs into a checksum that is printed. The run is repeated and the fastest taken.

What each figure includes: the C++ step computes its exogenous inputs (sin, RNG) and
stores nothing; ``kernel_ns_per_step`` reads pre-generated inputs but runs the product's
full step -- implementation checks, the configurable law and supervisor paths, events, and
a 324-byte sample record written to the ring every step, plus the plant with its delay line.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from pathlib import Path

SOURCE = r"""
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <random>

namespace {

struct Loop {
    double kx, kr;              // the adaptive gains
    double err2 = 0.0, rate2 = 0.0, sat = 0.0;
    double g00 = 0.0, g01 = 0.0, g11 = 0.0;
    int exceed = 0, freeze = 0, resets = 0;
    bool alarm = false;
    double last_reset = -1.0e9;
};

inline double clip(double v, double lo, double hi) { return std::max(lo, std::min(hi, v)); }

// one seed run of n steps; returns a checksum of every step's outputs
double run(int n, Loop& s) {
    const double dt = 0.01;
    const double am = -1.5, bm = 1.5, bp = 1.1;
    const double kx_safe = (am - (-0.8)) / bp, kr_safe = bm / bp;
    const double lo0 = -3.0, hi0 = 1.0, lo1 = 0.2, hi1 = 3.0;
    const double c0 = 0.5 * (lo0 + hi0), h0 = 0.5 * (hi0 - lo0);
    const double c1 = 0.5 * (lo1 + hi1), h1 = 0.5 * (hi1 - lo1);
    const double fast = std::exp(-dt / 1.0), slow = std::exp(-dt / 3.0);
    std::mt19937 rng(4);
    std::normal_distribution<double> gauss(0.0, 1.0);
    s = Loop();
    s.kx = kx_safe;
    s.kr = kr_safe;
    double x = 0.0, xm = 0.0, sum = 0.0;
    for (int k = 0; k < n; ++k) {
        const double t = k * dt;
        const double ap = t < 75.0 ? -0.8 : -1.05;
        const double r = t < 85.0 ? std::sin(0.45 * t) + 0.4 * std::sin(1.2 * t) : 0.15 * std::sin(0.2 * t);
        const double bias = (t >= 35.0 && t < 65.0) ? 0.5 : 0.0;
        const double noise = 0.025 * gauss(rng);
        xm += dt * (am * xm + bm * r);
        const double y = x + bias + noise;
        const double u_raw = s.kx * y + s.kr * r;
        const double u = clip(u_raw, -4.0, 4.0);
        x += dt * (ap * x + bp * u + 0.12 * std::sin(2.3 * t));
        const double e = y - xm;
        const double m2 = 1.0 + y * y + r * r;
        double d0 = 0.0, d1 = 0.0;
        if (s.freeze > 0) {
            --s.freeze;
        } else if (std::abs(e) <= 0.005) {
            d0 = -0.002 * (s.kx - kx_safe);
            d1 = -0.002 * (s.kr - kr_safe);
        } else {
            d0 = -10.0 * y * e / m2 - 0.002 * (s.kx - kx_safe);
            d1 = -8.0 * r * e / m2 - 0.002 * (s.kr - kr_safe);
        }
        s.kx = clip(s.kx + dt * d0, lo0, hi0);
        s.kr = clip(s.kr + dt * d1, lo1, hi1);
        s.err2 = fast * s.err2 + (1.0 - fast) * e * e;
        s.rate2 = fast * s.rate2 + (1.0 - fast) * (d0 * d0 + d1 * d1);
        s.sat = fast * s.sat + (1.0 - fast) * (std::abs(u_raw - u) > 1.0e-12 ? 1.0 : 0.0);
        s.g00 = slow * s.g00 + (1.0 - slow) * y * y;
        s.g01 = slow * s.g01 + (1.0 - slow) * y * r;
        s.g11 = slow * s.g11 + (1.0 - slow) * r * r;
        const double gd = s.g00 - s.g11;
        const double root = std::sqrt(std::max(0.0, gd * gd + 4.0 * s.g01 * s.g01));
        const double lam = std::max(0.0, 0.5 * (s.g00 + s.g11 - root));
        const double z0 = (s.kx - c0) / h0, z1 = (s.kr - c1) / h1;
        const double ratio = std::sqrt((z0 * z0 + z1 * z1) / 2.0);
        double J = 0.40 * (std::sqrt(s.err2) / 0.20) + 0.25 * ratio + 0.20 * (std::sqrt(s.rate2) / 1.50)
                   + 0.05 * s.sat + 0.10 * std::max(0.0, (0.04 - lam) / 0.04);
        if (ratio > 0.90) J = std::max(J, 1.10);
        if (J > 0.65) {
            ++s.exceed;
        } else if (J < 0.75 * 0.65) {
            s.exceed = std::max(0, s.exceed - 2);
        }
        if (!s.alarm && s.exceed * dt >= 0.70 && t - s.last_reset >= 8.0) {
            s.alarm = true;
            s.kx = (1.0 - 0.55) * s.kx + 0.55 * kx_safe;
            s.kr = (1.0 - 0.55) * s.kr + 0.55 * kr_safe;
            s.freeze = static_cast<int>(2.0 / dt);
            s.last_reset = t;
            s.exceed = 0;
            ++s.resets;
        }
        if (s.alarm && J < 0.36) s.alarm = false;
        // the row the seed writes, folded in instead of formatted
        sum += x + xm + u + s.kx + s.kr + J + lam + s.sat + (s.alarm ? 1.0 : 0.0) + (s.freeze > 0 ? 1.0 : 0.0);
    }
    return sum;
}

}  // namespace

int main(int argc, char** argv) {
    const int n = argc > 1 ? std::atoi(argv[1]) : 12000;
    const int repeats = argc > 2 ? std::atoi(argv[2]) : 50;
    double best = 1e300, check = 0.0;
    Loop s;
    for (int i = 0; i < repeats; ++i) {
        const auto t0 = std::chrono::steady_clock::now();
        check += run(n, s);
        const auto t1 = std::chrono::steady_clock::now();
        best = std::min(best, std::chrono::duration<double, std::nano>(t1 - t0).count() / n);
    }
    std::printf("%.6f %d %.17g %.17g %.17g\n", best, s.resets, s.kx, s.kr, check);
    return 0;
}
"""


def compiler() -> str | None:
    for name in ("c++", "g++", "clang++"):
        path = shutil.which(name)
        if path:
            return path
    return None


def build(workdir: Path) -> Path:
    """Write the program into ``workdir`` and compile it with -O2; returns the executable."""
    cxx = compiler()
    if cxx is None:
        raise FileNotFoundError("no C++ compiler (c++, g++ or clang++) on PATH")
    src = workdir / "seed_loop.cpp"
    exe = workdir / "seed_loop"
    src.write_text(SOURCE)
    subprocess.run([cxx, "-std=c++17", "-O2", str(src), "-o", str(exe)], check=True, capture_output=True, text=True)
    return exe


def time_program(exe: Path, steps: int = 12000, repeats: int = 50) -> dict:
    """Time a built program: ns/step (fastest run), the seed's reset count and final gains."""
    out = subprocess.run([str(exe), str(steps), str(repeats)], check=True, capture_output=True, text=True)
    ns, resets, kx, kr, check = out.stdout.split()
    return {"ns_per_step": float(ns), "resets": int(resets), "kx": float(kx), "kr": float(kr), "checksum": float(check)}


if __name__ == "__main__":
    with tempfile.TemporaryDirectory(prefix="mrac-cpp-seed-") as tmp:
        print(time_program(build(Path(tmp))))
