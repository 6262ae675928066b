// Negative control for scripts/sanitize.sh: an OpenMP loop with a real data
// race. ThreadSanitizer with the Archer tool must report it; if it does not,
// the TSan run of the test suite proves nothing and the script fails.
#include <cstdio>

int main() {
  long x = 0;
#pragma omp parallel for num_threads(2)
  for (int i = 0; i < 100000; ++i) x += i;  // the race
  std::printf("%ld\n", x);
  return 0;
}
