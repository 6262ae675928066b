#!/usr/bin/env bash
# Regenerate the numbers of docs/benchmarks.md on this machine:
#   bash bench/run_all.sh [OUTDIR]      (default build/bench-results)
# Needs: the package installed (pip install .), ../shared/data, and for the
# peer columns Debian's libembree-dev, libhwy-dev, libtbb-dev, libboost-dev,
# libnanoflann-dev, libfcl-dev.
# Run it on an otherwise idle machine; every table is best-of-N, and every
# ratio in it is measured side by side in one run.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-build/bench-results}
data=${ZORDER_DATA:-../shared/data}
mkdir -p "$out" build/raw

cmake -S . -B build/bench -DCMAKE_BUILD_TYPE=Release -DZORDER_BUILD_TESTS=OFF -DZORDER_CUDA=OFF > /dev/null
cmake --build build/bench -j"$(nproc)" > /dev/null

# Raw meshes for the C++ drivers (bench/mesh_io.hpp): the conversion bench/suite.py uses too.
python3 bench/suite.py --write-raw "$data" build/raw > /dev/null

{
  echo "# $(date -u +%Y-%m-%dT%H:%MZ) $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2) x $(nproc)"
  for bits in 30 63; do
    python3 -m zorder bench "$data"/*.npz --threads 1,2 --bits "$bits" --repeats 9
  done
} | tee "$out/table1.txt"

for bits in 30 63; do
  python3 -m zorder bench --tree octree "$data"/stanford_dragon_871k.npz "$data"/turbine_blade_decimated_199k.npz \
    "$data"/lidar_aerial_france_698k.npz --threads 1,2 --bits "$bits" --repeats 9
done | tee "$out/table2.txt"

[ -x build/bench/bench/bench_kdtree ] && for m in lidar_autzen_trim_110k lidar_aerial_france_698k; do
  ./build/bench/bench/bench_kdtree build/raw/$m.f64 5
done | tee "$out/kdtree.txt"

for cfg in "4 1" "2 1" "128 2"; do
  ./build/bench/bench/bench_build build/raw/stanford_dragon_871k 11 $cfg
done | tee "$out/lmax.txt"

[ -x build/bench/bench/bench_embree ] && for m in stanford_dragon_871k turbine_blade_decimated_199k stanford_bunny_69k; do
  ./build/bench/bench/bench_embree build/raw/$m 11
done | tee "$out/embree.txt"

[ -x build/bench/bench/bench_sort ] && ./build/bench/bench/bench_sort build/raw/stanford_dragon_871k 7 | tee "$out/sort.txt"
# Queries of issue 4: rays vs Embree 3, broad phase vs FCL, refit, kNN vs nanoflann.
[ -x build/bench/bench/bench_queries ] && ./build/bench/bench/bench_queries build/raw/stanford_dragon_871k \
  build/raw/lidar_autzen_trim_110k.f64 build/raw/lidar_aerial_france_698k.f64 --rounds 5 | tee "$out/queries.txt"
echo "results in $out"
