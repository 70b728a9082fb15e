/* Adaptive embedded Rosenbrock integration of x' = f(x, u), u held constant: one call
 * integrates one output chunk.  Template: armocp.rosenbrock fills in the tableaus (@NAME@
 * fields).  The model -- f, its Jacobian, the factorisation and solves -- is passed in as
 * CasADi-generated functions of another library, so one driver serves every model.
 *
 * Method (Hairer & Wanner 1996, Solving ODEs II, Sec. IV.7, in the form with the transformed
 * stages K_i):
 *     (1/(h gamma) I - J) K_i = f(x + sum_j a_ij K_j) + sum_j (c_ij / h) K_j,   J = df/dx(x)
 *     x_new = x + sum_i m_i K_i,       error estimate  e = sum_i e_i K_i
 * With G = I - h gamma J factored once per step attempt: K_i = G^-1 (h gamma f_i + sum_j
 * gamma c_ij K_j).  f, J (exact, by CasADi's AD), the factorisation of G and its solves are
 * generated C.  Each stage's argument and right-hand side is one pass over the state (all its
 * terms at once); a stiffly accurate method whose solution weights are its last stage's
 * argument weights plus that stage (RODAS4) gets x_new from that argument, as in Hairer &
 * Wanner's code RODAS.
 *
 * Error control: weighted RMS norm of e with weights 1 / (atol + rtol max(|x|, |x_new|))
 * (as CVODES); step-size choice with the predictive controller of Gustafsson (1994, ACM TOMS
 * 20:496; Hairer & Wanner, Sec. IV.8, the controller of their code RODAS).  Output at the
 * requested times: a method with a continuous extension (RODAS4: x(t + s h) = (1 - s) x + s
 * (x_new + (1 - s) (D1 + s D2)), D1, D2 combinations of the stages, Hairer & Wanner's code
 * RODAS) steps freely and interpolates; the others end a step at every output time.
 * (Hermite interpolation with f at both ends is not used: in a stiff component f amplifies
 * the state's error by the eigenvalue, 1e5 /s here, which the interpolant then carries
 * between the steps.)
 *
 * A session (ros_session) keeps the work space, f and J at the current state, the step-size
 * controller's history and, for a dense method, the last step, from one chunk to the next:
 * a chunk that continues the previous one (same inputs, starting from its last output) is
 * integrated as if both were one call -- its steps may cross the boundary between them and
 * the outputs there are interpolated -- so splitting a run into chunks costs nothing.  Any
 * other start is a restart of the one-step method (f and J anew, the controller's history
 * cleared, its proposed step kept).
 *
 * Delayed inputs (a model with nd > 0): the last nd entries of the model's input vector are
 * signals of the solution itself taken delay_j seconds ago, s_j(t - delay_j), where s =
 * sig(x, u) (e.g. afferent rates and motoneuron outputs of a spinal loop with conduction
 * delays).  They are read from the history of the accepted steps (the method of steps): each
 * accepted step keeps s at four nodes of its continuous extension (theta = 0, 1/3, 2/3, 1)
 * and s between them is the cubic through the four; before the session's start, s is the
 * constant given at the start (a settled history); a time beyond the last step reads that
 * step's cubic extrapolated (a step longer than the shortest delay; the error test judges
 * it).  The equation is then non-autonomous: stage i is taken at t + alpha_i h and its right-hand
 * side carries h gamma gamma_i h df/dt (Hairer & Wanner 1996, Sec. IV.7, eq. 7.25), df/dt =
 * (df/du_delayed) ds/dt by the model's ft.  Time is absolute across the session's calls: each
 * call starts where the last one ended.
 */
#include <float.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#ifndef casadi_real
#define casadi_real double
#endif
#ifndef casadi_int
#define casadi_int long long int
#endif

/* The passes over the state (elementwise: the same rounding at any vector width) are also
 * compiled for AVX2, chosen at load time where the processor has it (GCC's function
 * multi-versioning, with glibc's ifunc); without FMA, which -ffp-contract=off would forbid
 * anyway. */
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__GLIBC__)
#define ROS_VECTOR __attribute__((target_clones("avx2", "default")))
#else
#define ROS_VECTOR
#endif

#define MAX_STAGES @MAX_STAGES@
#define N_METHODS @N_METHODS@

typedef int (*casadi_fn)(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem);
typedef int (*casadi_work)(casadi_int *sz_arg, casadi_int *sz_res, casadi_int *sz_iw, casadi_int *sz_w);

/* the model: sizes and CasADi-generated functions */
typedef struct {
  int nx, nu, nnz_j, nnz_lu, ny;
  casadi_fn fj, f, lu, solve, h;   /* (x, u) -> (f, J);  (x, u) -> f;  (J, c) -> factors of I - c J;
                                      (factors, b) -> (I - c J)^-1 b;  (x, u) -> outputs y (or 0) */
  casadi_work fj_work, f_work, lu_work, solve_work, h_work;
  int nd;                          /* delayed inputs: the last nd of the nu inputs (0: none) */
  casadi_fn ft, sig;               /* (x, u, r) -> (df/du_delayed) r;  (x, u) -> the nd signals now */
  casadi_work ft_work, sig_work;
} ros_model;

typedef struct {
  int s;                                    /* stages */
  double gamma;                             /* diagonal gamma */
  double q;                                 /* order of the error estimate + 1: h ~ err^(-1/q) */
  double a[MAX_STAGES][MAX_STAGES];         /* stage arguments */
  double c[MAX_STAGES][MAX_STAGES];         /* stage couplings */
  double m[MAX_STAGES];                     /* solution weights */
  double e[MAX_STAGES];                     /* error-estimate weights */
  int newf[MAX_STAGES];                     /* 1: stage i evaluates f at its own argument */
  int dense;                                /* 1: continuous extension with d1, d2 */
  double d1[MAX_STAGES], d2[MAX_STAGES];
  double alpha[MAX_STAGES];                 /* stage times t + alpha_i h (non-autonomous) */
  double gsum[MAX_STAGES];                  /* gamma_i: weight of h df/dt in stage i */
} tableau;

static const tableau TABLEAUS[N_METHODS] = {
@TABLEAUS@
};

/* return codes (also in armocp.rosenbrock) */
enum { ROS_OK = 0, ROS_MAX_STEPS = 1, ROS_STEP_UNDERFLOW = 2, ROS_NONFINITE = 3, ROS_NO_MEMORY = 4,
       ROS_BAD_ARGUMENT = 5 };
/* statistics slots */
enum { ST_STEPS = 0, ST_REJECTED, ST_FEVALS, ST_JEVALS, ST_LU, ST_SOLVES, ST_N };

#define SAFETY 0.9
#define FAC_MIN 0.2   /* a new step is at least 0.2 h ... */
#define FAC_MAX 6.0   /* ... and at most 6 h */

typedef struct {
  const casadi_real **arg;
  casadi_real **res;
  casadi_int *iw;
  casadi_real *w;
} work_t;

/* the history of the delayed signals: a ring of accepted steps, each [t0, t1] with the
 * signals at the four nodes (`count` entries from `head`) */
typedef struct {
  int cap, head, count;
  double *t0, *t1, *v;                      /* v: cap x 4 x nd */
  double *delays, *initial;                 /* per signal */
  int *order;                               /* the signals sorted by delay */
  double dmax, start;                       /* largest delay; the session's start (absolute) */
  int set;                                  /* armocp_ros_delays has given delays and the start */
} history;

typedef struct {
  const ros_model *md;
  const tableau *tb;
  double rtol, hmax;
  double *atol;                             /* per state */
  work_t wk;
  double *mem;
  double *x, *x1, *f0, *f1, *J0, *J1, *lu, *K, *y, *rhs, *fi, *D1, *D2, *xp, *u, *last;
  int x1_from_arg;    /* x_new = (last stage's argument) + K_{s-1} */
  int err_stage;      /* >= 0: the error estimate is K_err_stage itself */
  /* state between calls */
  int ready;          /* f0, J0 hold f and J at x (time t) for inputs u */
  int carry;          /* the last call may be continued: it ended at t_end with output row `last` */
  int step_kept;      /* the last step [t_prev, t] (xp -> x, D1, D2) holds outputs still to give */
  double t, t_prev, t_end, h_next, hacc, erracc;
  int n_acc, reject, first;
  history hist;       /* delayed inputs (md->nd > 0) */
  double abs_end;     /* absolute time at which the last call ended */
  double *du, *ftv, *xn;  /* work: the delayed inputs' rates (nd), df/dt, a node's state */
  int ft_ready;           /* ftv holds df/dt at the current step's start */
  int chained;            /* the last step pushed ends where the next starts, with the same inputs */
} ros_session;

static int call(casadi_fn fn, work_t *wk, const double *a0, const double *a1, double *r0, double *r1) {
  wk->arg[0] = a0;
  wk->arg[1] = a1;
  wk->res[0] = r0;
  wk->res[1] = r1;
  return fn(wk->arg, wk->res, wk->iw, wk->w, 0);
}

static int call3(casadi_fn fn, work_t *wk, const double *a0, const double *a1, const double *a2, double *r0) {
  wk->arg[0] = a0;
  wk->arg[1] = a1;
  wk->arg[2] = a2;
  wk->res[0] = r0;
  return fn(wk->arg, wk->res, wk->iw, wk->w, 0);
}

static double wrms(int n, const double *v, const double *x0, const double *x1, double rtol, const double *atol) {
  double s = 0.0;
  int i;
  for (i = 0; i < n; ++i) {
    double ax = fabs(x0[i]), bx = x1 ? fabs(x1[i]) : ax;
    double r = v[i] / (atol[i] + rtol * (ax > bx ? ax : bx));
    s += r * r;
  }
  return sqrt(s / n);
}

static int all_finite(const double *v, int n) {
  /* NaN or inf anywhere makes a sum of v * 0 NaN, whatever the order of the terms: four
   * independent sums (vectorised) */
  int i;
  double s[4] = {0.0, 0.0, 0.0, 0.0};
  for (i = 0; i + 4 <= n; i += 4) {
    s[0] += v[i] * 0.0; s[1] += v[i + 1] * 0.0; s[2] += v[i + 2] * 0.0; s[3] += v[i + 3] * 0.0;
  }
  for (; i < n; ++i) s[0] += v[i] * 0.0;
  return s[0] + s[1] + s[2] + s[3] == 0.0;
}

/* out = scale * base + sum_j coef[j] * K_j over the stages j < n with coef[j] != 0, in one
 * pass, the terms added in the order of j (base 0: no base term). */
ROS_VECTOR static void combine(int NX, double *restrict out, const double *restrict base, double scale,
                    const double *restrict K, const double *coef, int n) {
  const double *k[MAX_STAGES];
  double c[MAX_STAGES];
  int j, m = 0, l, done;
  for (j = 0; j < n; ++j)
    if (coef[j] != 0.0) { k[m] = K + (size_t)j * NX; c[m] = coef[j]; ++m; }
  if (!base) {  /* the first term is the base */
    if (m == 0) { memset(out, 0, NX * sizeof *out); return; }
    base = k[0];
    scale = c[0];
    for (j = 1; j < m; ++j) { k[j - 1] = k[j]; c[j - 1] = c[j]; }
    --m;
  }
  switch (m) {
    case 0:
      for (l = 0; l < NX; ++l) out[l] = scale * base[l];
      return;
    case 1:
      for (l = 0; l < NX; ++l) out[l] = scale * base[l] + c[0] * k[0][l];
      return;
    case 2:
      for (l = 0; l < NX; ++l) out[l] = scale * base[l] + c[0] * k[0][l] + c[1] * k[1][l];
      return;
    case 3:
      for (l = 0; l < NX; ++l) out[l] = scale * base[l] + c[0] * k[0][l] + c[1] * k[1][l] + c[2] * k[2][l];
      return;
    default:
      for (l = 0; l < NX; ++l)
        out[l] = scale * base[l] + c[0] * k[0][l] + c[1] * k[1][l] + c[2] * k[2][l] + c[3] * k[3][l];
      for (done = 4; done < m; ++done) {
        const double *kj = k[done];
        double cj = c[done];
        for (l = 0; l < NX; ++l) out[l] += cj * kj[l];
      }
  }
}

/* ------------------------------------------------------------------ delayed inputs */
/* Where absolute time tau lies in the history: the entry (-1: before the start, the settled
 * values) and the cubic's weights w and their time derivatives dw on the entry's four nodes. */
static int hist_locate(const history *hs, double tau, double *w, double *dw) {
  int lo = 0, hi, e;
  double th, len;
  if (hs->count == 0 || tau <= hs->start) return -1;
  /* the first kept step that ends at or after tau (beyond the last: the last, extrapolated) */
  hi = hs->count - 1;
  while (lo < hi) {
    int mid = (lo + hi) / 2;
    if (hs->t1[(hs->head + mid) % hs->cap] < tau) lo = mid + 1; else hi = mid;
  }
  e = (hs->head + lo) % hs->cap;
  len = hs->t1[e] - hs->t0[e];
  th = (tau - hs->t0[e]) / len;
  /* cubic Lagrange basis on the nodes 0, 1/3, 2/3, 1 and its derivative, per second */
  w[0] = -4.5 * (th - 1.0 / 3) * (th - 2.0 / 3) * (th - 1.0);
  w[1] = 13.5 * th * (th - 2.0 / 3) * (th - 1.0);
  w[2] = -13.5 * th * (th - 1.0 / 3) * (th - 1.0);
  w[3] = 4.5 * th * (th - 1.0 / 3) * (th - 2.0 / 3);
  dw[0] = -4.5 * ((th - 2.0 / 3) * (th - 1.0) + (th - 1.0 / 3) * (th - 1.0) + (th - 1.0 / 3) * (th - 2.0 / 3)) / len;
  dw[1] = 13.5 * ((th - 2.0 / 3) * (th - 1.0) + th * (th - 1.0) + th * (th - 2.0 / 3)) / len;
  dw[2] = -13.5 * ((th - 1.0 / 3) * (th - 1.0) + th * (th - 1.0) + th * (th - 1.0 / 3)) / len;
  dw[3] = 4.5 * ((th - 1.0 / 3) * (th - 2.0 / 3) + th * (th - 2.0 / 3) + th * (th - 1.0 / 3)) / len;
  return e;
}

/* The delayed inputs at absolute time t, each signal j at t - delay_j: into `out` (nd values;
 * du: their time derivatives too, or 0).  Signals with the same delay (sorted by it) share one
 * search and one set of weights. */
static void delayed_values(const ros_session *s, double t, double *out, double *du) {
  const history *hs = &s->hist;
  int g = 0, j, nd = s->md->nd;
  double w[4], dw[4];
  while (g < nd) {
    double d = hs->delays[hs->order[g]];
    int e = hist_locate(hs, t - d, w, dw);
    for (; g < nd && hs->delays[hs->order[g]] == d; ++g) {
      j = hs->order[g];
      if (e < 0) {
        out[j] = hs->initial[j];
        if (du) du[j] = 0.0;
      } else {
        const double *v = hs->v + (size_t)e * 4 * nd + j;
        out[j] = w[0] * v[0] + w[1] * v[nd] + w[2] * v[2 * nd] + w[3] * v[3 * nd];
        if (du) du[j] = dw[0] * v[0] + dw[1] * v[nd] + dw[2] * v[2 * nd] + dw[3] * v[3 * nd];
      }
    }
  }
}

/* the delayed inputs at absolute time t into p's last nd entries (du: their rates, or 0) */
static void fill_delayed(ros_session *s, double t, double *du) {
  delayed_values(s, t, s->u + s->md->nu - s->md->nd, du);
}

/* the delayed inputs at absolute time t (nd values) */
static void delayed_row(const ros_session *s, double t, double *row) {
  delayed_values(s, t, row, 0);
}

/* append the accepted step [t0, t1] (absolute; x0 -> x1 with D1, D2) to the history: the
 * signals at its four nodes; steps older than the largest delay are dropped.  0: out of memory */
static int hist_push(ros_session *s, double t0, double t1, const double *x0, const double *x1) {
  history *hs = &s->hist;
  const ros_model *md = s->md;
  int k, l, e, NX = md->nx, nd = md->nd;
  while (hs->count > 1 && hs->t1[(hs->head + 1) % hs->cap] < t1 - hs->dmax) {
    hs->head = (hs->head + 1) % hs->cap;
    hs->count--;
  }
  if (hs->count == hs->cap) {  /* grow the ring, unrolled to start at 0 */
    int cap = 2 * hs->cap, n;
    double *nt0 = malloc(cap * sizeof *nt0), *nt1 = malloc(cap * sizeof *nt1);
    double *nv = malloc((size_t)cap * 4 * nd * sizeof *nv);
    if (!nt0 || !nt1 || !nv) { free(nt0); free(nt1); free(nv); return 0; }
    for (n = 0; n < hs->count; ++n) {
      int o = (hs->head + n) % hs->cap;
      nt0[n] = hs->t0[o];
      nt1[n] = hs->t1[o];
      memcpy(nv + (size_t)n * 4 * nd, hs->v + (size_t)o * 4 * nd, 4 * nd * sizeof *nv);
    }
    free(hs->t0); free(hs->t1); free(hs->v);
    hs->t0 = nt0; hs->t1 = nt1; hs->v = nv; hs->cap = cap; hs->head = 0;
  }
  e = (hs->head + hs->count) % hs->cap;
  hs->t0[e] = t0;
  hs->t1[e] = t1;
  for (k = 0; k < 4; ++k) {
    double th = k / 3.0, th1 = 1.0 - th;
    const double *xs = x0;
    if (k == 0 && s->chained) {  /* the step's start is the last step's end, same inputs: its signals */
      int prev = (hs->head + hs->count - 1) % hs->cap;
      if (hs->count > 0 && hs->t1[prev] == t0) {
        memcpy(hs->v + (size_t)e * 4 * nd, hs->v + ((size_t)prev * 4 + 3) * nd, nd * sizeof *hs->v);
        continue;
      }
    }
    if (k == 3) xs = x1;
    else if (k > 0) {
      for (l = 0; l < NX; ++l) s->xn[l] = th1 * x0[l] + th * (x1[l] + th1 * (s->D1[l] + th * s->D2[l]));
      xs = s->xn;
    }
    /* the signals at the node read their own delayed inputs at the node's time, from the
     * steps before this one (extrapolated where a delay is shorter than the step) */
    fill_delayed(s, t0 + th * (t1 - t0), 0);
    call(md->sig, &s->wk, xs, s->u, hs->v + ((size_t)e * 4 + k) * nd, 0);
  }
  hs->count++;
  s->chained = 1;
  return 1;
}

/* Delayed inputs for a session whose model has them: delays (s) and the settled values
 * before the start (both nd), the start at absolute time 0.  Returns ROS_* */
int armocp_ros_delays(ros_session *s, const double *delays, const double *initial) {
  history *hs = &s->hist;
  int j, nd = s->md->nd;
  if (nd <= 0 || !s->md->ft || !s->md->sig) return ROS_BAD_ARGUMENT;
  hs->dmax = 0.0;
  for (j = 0; j < nd; ++j) {
    int k;
    if (!(delays[j] > 0)) return ROS_BAD_ARGUMENT;
    hs->delays[j] = delays[j];
    hs->initial[j] = initial[j];
    if (delays[j] > hs->dmax) hs->dmax = delays[j];
    for (k = j; k > 0 && delays[hs->order[k - 1]] > delays[j]; --k) hs->order[k] = hs->order[k - 1];
    hs->order[k] = j;
  }
  hs->head = hs->count = 0;
  hs->start = 0.0;
  hs->set = 1;
  s->abs_end = 0.0;
  s->ready = s->carry = s->step_kept = 0;
  return ROS_OK;
}

void armocp_ros_close(ros_session *s) {
  if (!s) return;
  free(s->wk.arg); free(s->wk.res); free(s->wk.iw); free(s->mem);
  free(s->hist.t0); free(s->hist.t1); free(s->hist.v); free(s->hist.order);
  free(s);
}

/* A session for method `method` with opt = {rtol, hmax (<= 0: none)} and atol (one per
 * state); 0 when out of memory or with a bad argument.  A model with delayed inputs needs
 * armocp_ros_delays before its first call. */
ros_session *armocp_ros_open(const ros_model *md, int method, const double *opt, const double *atol) {
  ros_session *s;
  const tableau *tb;
  casadi_int na, nr, ni, nw, sz_arg = 3, sz_res = 2, sz_iw = 0, sz_w = 0;
  casadi_work works[6];
  int i, j, NX = md->nx, nd = md->nd, n_works = md->nd > 0 ? 6 : 4;
  if (method < 0 || method >= N_METHODS || !(opt[0] > 0)) return 0;
  for (i = 0; i < NX; ++i)
    if (!(atol[i] > 0)) return 0;
  if (nd > 0 && (!md->ft || !md->sig || nd > md->nu)) return 0;
  works[0] = md->fj_work; works[1] = md->f_work; works[2] = md->lu_work; works[3] = md->solve_work;
  works[4] = md->ft_work; works[5] = md->sig_work;
  s = calloc(1, sizeof *s);
  if (!s) return 0;
  tb = s->tb = &TABLEAUS[method];
  s->md = md;
  s->rtol = opt[0];
  s->hmax = opt[1] > 0 ? opt[1] : HUGE_VAL;
  for (i = 0; i < n_works; ++i) {
    works[i](&na, &nr, &ni, &nw);
    if (na > sz_arg) sz_arg = na;
    if (nr > sz_res) sz_res = nr;
    if (ni > sz_iw) sz_iw = ni;
    if (nw > sz_w) sz_w = nw;
  }
  s->wk.arg = malloc(sz_arg * sizeof *s->wk.arg);
  s->wk.res = malloc(sz_res * sizeof *s->wk.res);
  s->wk.iw = malloc((sz_iw + 1) * sizeof *s->wk.iw);
  s->mem = malloc((sz_w + 1 + (14 + MAX_STAGES) * (size_t)NX + md->nu + 2 * (size_t)md->nnz_j
                   + md->nnz_lu + 3 * (size_t)nd) * sizeof *s->mem);
  if (nd > 0) {
    s->hist.cap = 64;
    s->hist.t0 = malloc(s->hist.cap * sizeof *s->hist.t0);
    s->hist.t1 = malloc(s->hist.cap * sizeof *s->hist.t1);
    s->hist.v = malloc((size_t)s->hist.cap * 4 * nd * sizeof *s->hist.v);
    s->hist.order = malloc(nd * sizeof *s->hist.order);
  }
  if (!s->wk.arg || !s->wk.res || !s->wk.iw || !s->mem
      || (nd > 0 && (!s->hist.t0 || !s->hist.t1 || !s->hist.v || !s->hist.order))) {
    armocp_ros_close(s);
    return 0;
  }
  s->wk.w = s->mem;
  s->x = s->mem + sz_w + 1;
  s->x1 = s->x + NX; s->f0 = s->x1 + NX; s->f1 = s->f0 + NX; s->y = s->f1 + NX; s->rhs = s->y + NX;
  s->fi = s->rhs + NX; s->D1 = s->fi + NX; s->D2 = s->D1 + NX; s->xp = s->D2 + NX; s->last = s->xp + NX;
  s->u = s->last + NX; s->K = s->u + md->nu; s->J0 = s->K + MAX_STAGES * (size_t)NX; s->J1 = s->J0 + md->nnz_j;
  s->lu = s->J1 + md->nnz_j;
  s->atol = s->lu + md->nnz_lu;
  memcpy(s->atol, atol, NX * sizeof *s->atol);
  s->ftv = s->atol + NX; s->xn = s->ftv + NX; s->du = s->xn + NX;
  s->hist.delays = s->du + nd; s->hist.initial = s->hist.delays + nd;
  /* x_new from the last stage's argument: m_j = a_{s-1,j} (j < s-1), m_{s-1} = 1 */
  s->x1_from_arg = tb->s > 1 && tb->newf[tb->s - 1] && tb->m[tb->s - 1] == 1.0;
  for (j = 0; j < tb->s - 1 && s->x1_from_arg; ++j) s->x1_from_arg = tb->m[j] == tb->a[tb->s - 1][j];
  /* the error estimate is one stage */
  s->err_stage = -1;
  for (j = 0; j < tb->s; ++j) {
    if (tb->e[j] == 1.0 && s->err_stage < 0) s->err_stage = j;
    else if (tb->e[j] != 0.0) { s->err_stage = -1; break; }
  }
  return s;
}

/* Integrate from t_out[0] (state x0) through t_out[1..n_out-1], writing X (n_out x NX, row
 * major; row 0 = x0).  continues: 1 when the next call will continue this one (the same
 * inputs, from its last output): a dense method may then step past t_out[n_out-1].
 * max_steps: most step attempts in this call.  h_io: in, the first step to try at a restart
 * (<= 0: the session's proposal, or one chosen from f); out, the next step the controller
 * proposes.  stats (ST_N counters) are incremented.  On return *n_done rows of X are filled
 * and *t_fail is the time reached.  Returns a ROS_* code. */
ROS_VECTOR int armocp_ros_chunk(ros_session *s, const double *x0, const double *u, int n_out, const double *t_out,
                     double *X, int continues, double *h_io, long long max_steps, long long *stats,
                     double *t_fail, int *n_done, double *P) {
  const ros_model *md = s->md;
  const tableau *tb = s->tb;
  const int NX = md->nx, NNZ_J = md->nnz_j, ND = md->nd, NU_OWN = md->nu - md->nd;
  const double rtol = s->rtol, *atol = s->atol, hmax = s->hmax;
  double *x = s->x, *x1 = s->x1, *f0 = s->f0, *f1 = s->f1, *J0 = s->J0, *J1 = s->J1, *K = s->K;
  double t = t_out[0], t_end, h, hg, coef[MAX_STAGES];
  /* absolute time = base + t: this call starts where the last one ended */
  const double base = s->abs_end - t_out[0];
  int k = 1, i, j, l, status = ROS_OK, nonfinite = 0;
  long long steps_here = 0;

  *n_done = 0;
  *t_fail = t_out[0];
  if (n_out < 1 || (ND && !s->hist.set)) return ROS_BAD_ARGUMENT;
  t_end = t_out[n_out - 1];
  memcpy(X, x0, NX * sizeof *X);
  if (ND && P) delayed_row(s, base + t_out[0], P);
  *n_done = 1;
  if (s->ready && s->carry && memcmp(u, s->u, NU_OWN * sizeof *u) == 0
      && memcmp(x0, s->last, NX * sizeof *x0) == 0) {
    /* the continuation of the last call: its time t_end is this call's t_out[0] */
    double shift = s->t_end - t_out[0];
    s->t -= shift;
    s->t_prev -= shift;
  } else {  /* a restart */
    memcpy(x, x0, NX * sizeof *x);
    memcpy(s->u, u, NU_OWN * sizeof *u);
    s->ready = s->step_kept = 0;
    s->t = t_out[0];
    if (ND) fill_delayed(s, base + s->t, 0);
    s->ft_ready = s->chained = 0;
    call(md->fj, &s->wk, x, s->u, f0, J0);
    stats[ST_FEVALS]++;
    stats[ST_JEVALS]++;
    if (!all_finite(f0, NX) || !all_finite(J0, NNZ_J)) { status = ROS_NONFINITE; goto done; }
    s->ready = 1;
    h = *h_io > 0 ? *h_io : s->h_next;
    s->first = !(h > 0);  /* a guessed first step that fails is cut hard; a carried-over one by the error */
    if (!(h > 0)) {  /* a first step from the size of x and f (Hairer & Wanner I, Sec. II.4) */
      double d0 = wrms(NX, x, x, 0, rtol, atol), d1 = wrms(NX, f0, x, 0, rtol, atol);
      h = (d0 < 1e-5 || d1 < 1e-5) ? 1e-6 : 0.01 * d0 / d1;
    }
    if (h > hmax) h = hmax;
    s->h_next = h;
    s->n_acc = s->reject = 0;
  }
  s->carry = 0;
  t = s->t;

  while (k < n_out) {
    int last = 0;
    double hmin = 10.0 * DBL_EPSILON * (fabs(t) > 1.0 ? fabs(t) : 1.0);
    double target;
    if (s->step_kept) {  /* outputs inside the last step: its continuous extension */
      while (k < n_out && t_out[k] <= t) {
        double *row = X + (size_t)k * NX;
        if (t_out[k] == t) {
          memcpy(row, x, NX * sizeof *row);
        } else {
          double th = (t_out[k] - s->t_prev) / (t - s->t_prev), th1 = 1.0 - th;
          const double *xp = s->xp, *D1 = s->D1, *D2 = s->D2;
          for (l = 0; l < NX; ++l) row[l] = th1 * xp[l] + th * (x[l] + th1 * (D1[l] + th * D2[l]));
        }
        if (ND && P) delayed_row(s, base + t_out[k], P + (size_t)k * ND);
        ++k;
        *n_done = k;
      }
      if (k >= n_out) break;
      s->step_kept = 0;
    }
    /* where this step may end at the latest */
    target = !tb->dense ? t_out[k] : continues ? HUGE_VAL : t_end;
    h = s->h_next;
    if (h > hmax) h = hmax;
    if (t + h >= target) { h = target - t; last = 1; }
    if (h < hmin) { status = nonfinite ? ROS_NONFINITE : ROS_STEP_UNDERFLOW; goto done; }
    if (steps_here >= max_steps) { status = ROS_MAX_STEPS; goto done; }
    hg = h * tb->gamma;
    call(md->lu, &s->wk, J0, &hg, s->lu, 0);
    stats[ST_LU]++;
    if (ND && !s->ft_ready) {  /* df/dt at the step's start, through the delayed inputs' rates */
      fill_delayed(s, base + t, s->du);
      call3(md->ft, &s->wk, x, s->u, s->du, s->ftv);
      s->ft_ready = 1;  /* until the step is taken or the run restarts */
    }
    {
      const double *fv = f0;  /* f at the stage's argument */
      for (i = 0; i < tb->s; ++i) {
        if (i > 0 && tb->newf[i]) {  /* y: the stage's argument (after the loop: the last stage's) */
          combine(NX, s->y, x, 1.0, K, tb->a[i], i);
          if (ND) fill_delayed(s, base + t + tb->alpha[i] * h, 0);
          call(md->f, &s->wk, s->y, s->u, s->fi, 0);
          stats[ST_FEVALS]++;
          fv = s->fi;
        }
        for (j = 0; j < i; ++j) coef[j] = tb->gamma * tb->c[i][j];
        combine(NX, s->rhs, fv, hg, K, coef, i);  /* h gamma f_i + sum_j gamma c_ij K_j */
        if (ND && tb->gsum[i] != 0.0) {  /* + h gamma gamma_i h df/dt */
          const double w = hg * tb->gsum[i] * h;
          for (l = 0; l < NX; ++l) s->rhs[l] += w * s->ftv[l];
        }
        call(md->solve, &s->wk, s->lu, s->rhs, K + (size_t)i * NX, 0);
        stats[ST_SOLVES]++;
      }
    }
    {
      const double *err;
      double e, fac;
      int finite;
      if (s->x1_from_arg) {  /* y holds the last stage's argument */
        const double *ks = K + (size_t)(tb->s - 1) * NX;
        for (l = 0; l < NX; ++l) x1[l] = s->y[l] + ks[l];
      } else {
        combine(NX, x1, x, 1.0, K, tb->m, tb->s);
      }
      if (s->err_stage >= 0) {
        err = K + (size_t)s->err_stage * NX;
      } else {
        combine(NX, s->rhs, 0, 1.0, K, tb->e, tb->s);
        err = s->rhs;
      }
      e = wrms(NX, err, x, x1, rtol, atol);
      finite = isfinite(e);
      if (finite && e <= 1.0) {  /* f and J at the new point: the next step's first stage */
        double t1 = last ? target : t + h;
        if (ND) {  /* the step joins the history first: the delayed inputs at t1 may read it */
          combine(NX, s->D1, 0, 1.0, K, tb->d1, tb->s);
          combine(NX, s->D2, 0, 1.0, K, tb->d2, tb->s);
          if (!hist_push(s, base + t, base + t1, x, x1)) { status = ROS_NO_MEMORY; goto done; }
          fill_delayed(s, base + t1, 0);
        }
        call(md->fj, &s->wk, x1, s->u, f1, J1);
        stats[ST_FEVALS]++;
        stats[ST_JEVALS]++;
        finite = all_finite(f1, NX) && all_finite(J1, NNZ_J);
        if (ND && !finite) s->hist.count--;  /* the step is not taken */
        if (ND && finite) s->ft_ready = 0;   /* a new step's start */
      }
      stats[ST_REJECTED] += !(finite && e <= 1.0);
      steps_here++;
      if (!finite) {  /* NaN or inf in the stages or in f at the new point: a much shorter step */
        nonfinite = 1;
        s->h_next = 0.25 * h;
        s->reject = 1;
        continue;
      }
      nonfinite = 0;
      fac = SAFETY * pow(e > 1e-10 ? e : 1e-10, -1.0 / tb->q);
      if (fac < FAC_MIN) fac = FAC_MIN;
      if (fac > FAC_MAX) fac = FAC_MAX;
      if (e > 1.0) {
        s->h_next = (s->first ? 0.1 : fac) * h;
        s->reject = 1;
        continue;
      }
      /* accepted */
      stats[ST_STEPS]++;
      s->n_acc++;
      if (s->n_acc > 1) {  /* Gustafsson's predictive controller */
        double gus = (h / s->hacc) * pow((e > 1e-10 ? e : 1e-10) * e / s->erracc, -1.0 / tb->q) * SAFETY;
        if (gus < FAC_MIN) gus = FAC_MIN;
        if (gus > FAC_MAX) gus = FAC_MAX;
        if (gus < fac) fac = gus;
      }
      s->hacc = h;
      s->erracc = e > 1e-2 ? e : 1e-2;
      if (s->reject && fac > 1.0) fac = 1.0;  /* no growth right after a rejection */
      s->reject = 0;
      s->first = 0;
      {
        double t1 = last ? target : t + h, hn = fac * h;
        /* a step shortened to end at an output time does not shrink the next proposal */
        s->h_next = (last && s->h_next > hn) ? s->h_next : hn;
        if (tb->dense && t_out[k] < t1) {  /* outputs inside this step: keep what interpolates them */
          if (!ND) {  /* (with delayed inputs D1, D2 were formed for the history already) */
            combine(NX, s->D1, 0, 1.0, K, tb->d1, tb->s);
            combine(NX, s->D2, 0, 1.0, K, tb->d2, tb->s);
          }
          { double *sw = s->xp; s->xp = x; x = sw; }
          s->step_kept = 1;
        } else if (t_out[k] == t1) {
          memcpy(X + (size_t)k * NX, x1, NX * sizeof *X);
          if (ND && P) delayed_row(s, base + t1, P + (size_t)k * ND);
          ++k;
          *n_done = k;
        }
        s->t_prev = t;
        t = t1;
        { double *sw = x; x = x1; x1 = sw; }
        { double *sw = f0; f0 = f1; f1 = sw; }
        { double *sw = J0; J0 = J1; J1 = sw; }
      }
    }
  }
  if (status == ROS_OK) {
    s->carry = 1;
    s->t_end = t_end;
    s->abs_end = base + t_end;
    memcpy(s->last, X + (size_t)(n_out - 1) * NX, NX * sizeof *s->last);
  }
done:
  s->x = x; s->x1 = x1; s->f0 = f0; s->f1 = f1; s->J0 = J0; s->J1 = J1;
  s->t = t;
  if (status != ROS_OK) s->ready = s->carry = s->step_kept = 0;
  *t_fail = status == ROS_OK ? t_end : t;
  *h_io = s->h_next;
  return status;
}

/* The outputs y = h(x, u) at n samples: X (n x nx), U (n x nu), Y (n x ny), row major.
 * Returns ROS_BAD_ARGUMENT without an output function, ROS_NO_MEMORY. */
int armocp_ros_outputs(const ros_model *md, int n, const double *X, const double *U, double *Y) {
  casadi_int na, nr, ni, nw;
  work_t wk;
  int k;
  if (!md->h) return ROS_BAD_ARGUMENT;
  md->h_work(&na, &nr, &ni, &nw);
  wk.arg = malloc((na > 2 ? na : 2) * sizeof *wk.arg);
  wk.res = malloc((nr > 2 ? nr : 2) * sizeof *wk.res);
  wk.iw = malloc((ni + 1) * sizeof *wk.iw);
  wk.w = malloc((nw + 1) * sizeof *wk.w);
  if (!wk.arg || !wk.res || !wk.iw || !wk.w) {
    free(wk.arg); free(wk.res); free(wk.iw); free(wk.w);
    return ROS_NO_MEMORY;
  }
  for (k = 0; k < n; ++k)
    call(md->h, &wk, X + (size_t)k * md->nx, U + (size_t)k * md->nu, Y + (size_t)k * md->ny, 0);
  free(wk.arg); free(wk.res); free(wk.iw); free(wk.w);
  return ROS_OK;
}
