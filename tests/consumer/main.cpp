#include <zorder/zorder.hpp>

#include <cstdio>

int main() {
  const float pts[] = {0, 0, 0, 1, 1, 1, 0.5f, 0.25f, 0.75f, 0.1f, 0.9f, 0.3f};
  const auto t = zorder::build_bvh(zorder::cpu{}, zorder::point_source<float>{pts, 4});
  std::printf("%lld primitives, root box x in [%g, %g]\n", (long long)t.n, t.lower[0], t.upper[0]);
  return t.n == 4 && t.lower[0] == 0.0f && t.upper[0] == 1.0f ? 0 : 1;
}
