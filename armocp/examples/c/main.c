/* Standalone C example of the exported virtual arm: no Python at run time.
 *
 * Runs ARMOCP_EXAMPLE_T_END seconds (1 s) of the arm from the settled state and constant
 * alpha/gamma inputs written by armocp.export_c into <config>_example.h, with the
 * exported fixed-step integrator (ROS2, ARMOCP_STEP_S = 1 ms), then prints the final joint
 * angles (rad) and the afferents Ia, II, Ib (pulses/s) of every muscle, one "name value"
 * per line on stdout; the wall time goes to stderr.
 *
 * Build (see the Makefile; OUT is the export directory, e.g. from `armocp export --out OUT`):
 *   cc -O2 -I OUT main.c -L OUT -larmocp_va6 -Wl,-rpath,OUT -lm -o arm_va6
 * or without the shared library, compiling the generated code in:
 *   cc -O2 -I OUT main.c OUT/armocp_va6.c OUT/armocp_va6_step.c -lm -o arm_va6
 * Another configuration: -DARMOCP_EXAMPLE_HEADER='"armocp_va15_example.h"'.
 */
#define _POSIX_C_SOURCE 199309L /* clock_gettime under -std=c99 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#ifndef ARMOCP_EXAMPLE_HEADER
#define ARMOCP_EXAMPLE_HEADER "armocp_va6_example.h"
#endif
#include ARMOCP_EXAMPLE_HEADER

typedef int (*armocp_fn)(const casadi_real **, casadi_real **, casadi_int *, casadi_real *, int);

/* a CasADi-generated function with its work arrays */
typedef struct {
  armocp_fn fn;
  const casadi_real **arg;
  casadi_real **res;
  casadi_int *iw;
  casadi_real *w;
} call_t;

static call_t prepare(armocp_fn fn, int (*work)(casadi_int *, casadi_int *, casadi_int *, casadi_int *)) {
  casadi_int n_arg, n_res, n_iw, n_w;
  call_t c;
  work(&n_arg, &n_res, &n_iw, &n_w);
  c.fn = fn;
  c.arg = calloc((size_t)n_arg + 1, sizeof(*c.arg));
  c.res = calloc((size_t)n_res + 1, sizeof(*c.res));
  c.iw = calloc((size_t)n_iw + 1, sizeof(*c.iw));
  c.w = calloc((size_t)n_w + 1, sizeof(*c.w));
  if (!c.arg || !c.res || !c.iw || !c.w) {
    fprintf(stderr, "armocp example: out of memory\n");
    exit(1);
  }
  return c;
}

static int ends_with(const char *s, const char *suffix) {
  size_t n = strlen(s), m = strlen(suffix);
  return n >= m && strcmp(s + n - m, suffix) == 0;
}

int main(void) {
  static casadi_real x[ARMOCP_NX], x_next[ARMOCP_NX], y[ARMOCP_NY];
  call_t step = prepare(ARMOCP_STEP, ARMOCP_STEP_WORK);
  call_t out = prepare(ARMOCP_H, ARMOCP_H_WORK);
  long n_steps = (long)(ARMOCP_EXAMPLE_T_END / ARMOCP_STEP_S + 0.5);
  struct timespec t0, t1;
  double wall;
  long k;
  int i;

  memcpy(x, ARMOCP_EXAMPLE_X0, sizeof x);
  step.arg[0] = x;
  step.arg[1] = ARMOCP_EXAMPLE_U; /* held constant */
  step.res[0] = x_next;
  clock_gettime(CLOCK_MONOTONIC, &t0);
  for (k = 0; k < n_steps; ++k) {
    if (step.fn(step.arg, step.res, step.iw, step.w, 0)) {
      fprintf(stderr, "armocp example: step %ld failed\n", k);
      return 1;
    }
    memcpy(x, x_next, sizeof x);
  }
  clock_gettime(CLOCK_MONOTONIC, &t1);
  wall = (double)(t1.tv_sec - t0.tv_sec) + 1e-9 * (double)(t1.tv_nsec - t0.tv_nsec);

  out.arg[0] = x;
  out.arg[1] = ARMOCP_EXAMPLE_U;
  out.res[0] = y;
  if (out.fn(out.arg, out.res, out.iw, out.w, 0)) {
    fprintf(stderr, "armocp example: outputs failed\n");
    return 1;
  }
  printf("t %.17g\n", (double)n_steps * ARMOCP_STEP_S);
  for (i = 0; i < ARMOCP_NQ; ++i) printf("%s %.17g\n", ARMOCP_X_NAMES[i], x[i]);
  for (i = 0; i < ARMOCP_NY; ++i) {
    const char *name = ARMOCP_Y_NAMES[i];
    if (ends_with(name, ".Ia") || ends_with(name, ".II") || ends_with(name, ".Ib")) printf("%s %.17g\n", name, y[i]);
  }
  fprintf(stderr, "%s: %ld steps of %g s in %.4f s wall (%.0fx real time)\n", ARMOCP_CONFIG, n_steps,
          ARMOCP_STEP_S, wall, (double)n_steps * ARMOCP_STEP_S / wall);
  return 0;
}
