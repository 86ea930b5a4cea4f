#include "parasight/reconstruction/low_rank.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <numeric>
#include <random>

#include <Eigen/Cholesky>
#include <Eigen/QR>

#include "parasight/common/time.h"

namespace parasight::reconstruction {
namespace {

using Clock = std::chrono::steady_clock;

// The observed entries, by column (CSC) and by row (CSR).
struct Observations {
  struct Entry {
    int index;  // row (in a column list) or column (in a row list)
    double weight;
    double value;
  };
  std::vector<int> col_start, row_start;
  std::vector<Entry> by_col, by_row;
  int count = 0;

  explicit Observations(const LowRankProblem& p) {
    const int m = p.rows(), n = p.cols();
    col_start.assign(static_cast<std::size_t>(n) + 1, 0);
    row_start.assign(static_cast<std::size_t>(m) + 1, 0);
    for (int j = 0; j < n; ++j) {
      for (int i = 0; i < m; ++i) {
        if (p.weights(i, j) > 0.0) {
          by_col.push_back({i, p.weights(i, j), p.values(i, j)});
          ++row_start[static_cast<std::size_t>(i) + 1];
        }
      }
      col_start[static_cast<std::size_t>(j) + 1] = static_cast<int>(by_col.size());
    }
    count = static_cast<int>(by_col.size());
    for (int i = 0; i < m; ++i) row_start[static_cast<std::size_t>(i) + 1] += row_start[static_cast<std::size_t>(i)];
    by_row.resize(by_col.size());
    std::vector<int> fill(row_start.begin(), row_start.end() - 1);
    for (int j = 0; j < n; ++j) {
      for (int k = col_start[static_cast<std::size_t>(j)]; k < col_start[static_cast<std::size_t>(j) + 1]; ++k) {
        const Entry& e = by_col[static_cast<std::size_t>(k)];
        by_row[static_cast<std::size_t>(fill[static_cast<std::size_t>(e.index)]++)] = {j, e.weight, e.value};
      }
    }
  }
  int ColumnCount(int j) const { return col_start[static_cast<std::size_t>(j) + 1] - col_start[static_cast<std::size_t>(j)]; }
  int RowCount(int i) const { return row_start[static_cast<std::size_t>(i) + 1] - row_start[static_cast<std::size_t>(i)]; }
};


// Reusable buffers for the small per-column least squares (no allocation per column).
struct ColumnWorkspace {
  explicit ColumnWorkspace(int r) : normal(r, r), rhs(r) {}
  Eigen::MatrixXd normal;
  Eigen::VectorXd rhs;
};

// Weighted least squares for one column's shape: min || w (x - t - A s) ||^2 (+ ridge), over the
// rows marked in `rows_known` (all when null). Returns false when the system is singular.
bool SolveColumn(const Observations& obs, int j, const Eigen::MatrixXd& a, const Eigen::VectorXd* t,
                 double ridge, Eigen::VectorXd* s, const std::vector<char>* rows_known = nullptr,
                 ColumnWorkspace* workspace = nullptr) {
  const int r = static_cast<int>(a.cols());
  ColumnWorkspace local(workspace ? 0 : r);
  ColumnWorkspace& ws = workspace ? *workspace : local;
  Eigen::MatrixXd& normal = ws.normal;
  Eigen::VectorXd& rhs = ws.rhs;
  normal.setZero();
  rhs.setZero();
  for (int k = obs.col_start[static_cast<std::size_t>(j)]; k < obs.col_start[static_cast<std::size_t>(j) + 1]; ++k) {
    const auto& e = obs.by_col[static_cast<std::size_t>(k)];
    if (rows_known && !(*rows_known)[static_cast<std::size_t>(e.index)]) continue;
    const double w2 = e.weight * e.weight;
    const double target = w2 * (e.value - (t ? (*t)(e.index) : 0.0));
    // Upper triangle by hand: Eigen's dynamic outer products cost more than these few flops.
    for (int l = 0; l < r; ++l) {
      const double al = a(e.index, l);
      rhs(l) += target * al;
      const double wl = w2 * al;
      for (int k2 = 0; k2 <= l; ++k2) normal(k2, l) += wl * a(e.index, k2);
    }
  }
  normal.diagonal().array() += ridge * std::max(normal.trace(), 1e-300);
  // Cholesky by hand on the upper triangle (L^T stored there), then two substitutions: r is 3 or
  // 4 here and this runs for every column at every cost evaluation.
  for (int l = 0; l < r; ++l) {
    double d = normal(l, l);
    for (int i = 0; i < l; ++i) d -= normal(i, l) * normal(i, l);
    if (!(d > 0.0)) return false;
    const double root = std::sqrt(d);
    normal(l, l) = root;
    for (int k = l + 1; k < r; ++k) {
      double v = normal(l, k);
      for (int i = 0; i < l; ++i) v -= normal(i, l) * normal(i, k);
      normal(l, k) = v / root;
    }
  }
  s->resize(r);
  for (int l = 0; l < r; ++l) {  // L y = rhs, L(l, i) = normal(i, l)
    double v = rhs(l);
    for (int i = 0; i < l; ++i) v -= normal(i, l) * (*s)(i);
    (*s)(l) = v / normal(l, l);
  }
  for (int l = r - 1; l >= 0; --l) {  // L^T x = y
    double v = (*s)(l);
    for (int k = l + 1; k < r; ++k) v -= normal(l, k) * (*s)(k);
    (*s)(l) = v / normal(l, l);
  }
  return s->allFinite();
}

// Weighted least squares for one row's motion given the shapes: min || w (x - [S 1][a; t]) ||^2,
// over the columns marked in `cols_known` (all when null).
bool SolveRow(const Observations& obs, int i, const Eigen::MatrixXd& s, bool affine, Eigen::VectorXd* out,
              const std::vector<char>* cols_known = nullptr) {
  const int r = static_cast<int>(s.cols()) + (affine ? 1 : 0);
  Eigen::MatrixXd normal = Eigen::MatrixXd::Zero(r, r);
  Eigen::VectorXd rhs = Eigen::VectorXd::Zero(r);
  Eigen::VectorXd design(r);
  for (int k = obs.row_start[static_cast<std::size_t>(i)]; k < obs.row_start[static_cast<std::size_t>(i) + 1]; ++k) {
    const auto& e = obs.by_row[static_cast<std::size_t>(k)];
    if (cols_known && !(*cols_known)[static_cast<std::size_t>(e.index)]) continue;
    const double w2 = e.weight * e.weight;
    design.head(s.cols()) = s.row(e.index).transpose();
    if (affine) design(r - 1) = 1.0;
    normal.noalias() += w2 * design * design.transpose();
    rhs.noalias() += w2 * e.value * design;
  }
  normal.diagonal().array() += 1e-12 * std::max(normal.trace(), 1e-300);
  Eigen::LDLT<Eigen::MatrixXd> ldlt(normal);
  if (ldlt.info() != Eigen::Success) return false;
  *out = ldlt.solve(rhs);
  return out->allFinite();
}

// Orthonormalizes A (thin QR) and removes A's span from t; the cost is unchanged.
void Retract(Eigen::MatrixXd* a, Eigen::VectorXd* t) {
  Eigen::HouseholderQR<Eigen::MatrixXd> qr(*a);
  *a = qr.householderQ() * Eigen::MatrixXd::Identity(a->rows(), a->cols());
  if (t && t->size() > 0) *t -= *a * (a->transpose() * *t);
}

// A's rows stored contiguously (row-major), so the per-column kernels below read one row as R
// consecutive doubles.
using RowMajorMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

// One column's shape for U = [A t] (the weighted least squares of SolveColumn) with R fixed at
// compile time, then its weighted residuals; adds its squared residuals to *cost. This runs for
// every column at every cost evaluation, and at R = 3 or 4 fixed-size Eigen is several times
// faster than the dynamic code.
template <int R>
bool EliminateColumnFixed(const Observations& obs, int j, const RowMajorMatrix& a, const Eigen::VectorXd* t,
                          double ridge, double* shape, double* residual, double* cost) {
  using Vec = Eigen::Matrix<double, R, 1>;
  using Mat = Eigen::Matrix<double, R, R>;
  Mat normal = Mat::Zero();
  Vec rhs = Vec::Zero();
  const int begin = obs.col_start[static_cast<std::size_t>(j)], end = obs.col_start[static_cast<std::size_t>(j) + 1];
  for (int k = begin; k < end; ++k) {
    const auto& e = obs.by_col[static_cast<std::size_t>(k)];
    const Eigen::Map<const Vec> ai(a.data() + static_cast<Eigen::Index>(e.index) * R);
    const double w2 = e.weight * e.weight;
    normal.noalias() += (w2 * ai) * ai.transpose();
    rhs.noalias() += (w2 * (e.value - (t ? (*t)(e.index) : 0.0))) * ai;
  }
  normal.diagonal().array() += ridge * std::max(normal.trace(), 1e-300);
  const Eigen::LLT<Mat> llt(normal);
  if (llt.info() != Eigen::Success) return false;
  const Vec s = llt.solve(rhs);
  if (!s.allFinite()) return false;
  for (int k = begin; k < end; ++k) {
    const auto& e = obs.by_col[static_cast<std::size_t>(k)];
    const Eigen::Map<const Vec> ai(a.data() + static_cast<Eigen::Index>(e.index) * R);
    const double rk = e.weight * (e.value - ai.dot(s) - (t ? (*t)(e.index) : 0.0));
    residual[k - begin] = rk;
    *cost += rk * rk;
  }
  for (int l = 0; l < R; ++l) shape[l] = s(l);
  return true;
}

// One column's RW2 Gauss-Newton blocks and gradient with the rank R and the width W of
// U = [A t] fixed at compile time (W = R, or R + 1 for the affine form). With A_j the column's
// weighted rows of A and A_j^T A_j = L L^T, the projector is P_j = I - B B^T, B = A_j L^-T;
// block (a, b) += w_a w_b P_j(a, b) v v^T over the upper triangle (a <= b) and the gradient
// -= w_a r_a v, v = [s_j; 1]. The entries of a column are in increasing row order, so a <= b is
// kb >= ka. `rows_b` is scratch for p x R values. This is the solver's inner loop; fixed-size
// Eigen makes it several times faster than the dynamic code.
template <int R, int W>
bool AddColumnGaussNewtonFixed(const Observations::Entry* entries, int p, const double* residual,
                               const RowMajorMatrix& a, const double* shape, double ridge, double* h,
                               Eigen::Index stride, double* gradient, double* rows_b) {
  using RowR = Eigen::Matrix<double, 1, R>;
  using MatR = Eigen::Matrix<double, R, R>;
  using VecW = Eigen::Matrix<double, W, 1>;
  using MatW = Eigen::Matrix<double, W, W>;
  MatR normal = MatR::Zero();
  for (int k = 0; k < p; ++k) {
    const RowR ak = entries[k].weight * Eigen::Map<const RowR>(a.data() + static_cast<Eigen::Index>(entries[k].index) * R);
    normal.noalias() += ak.transpose() * ak;
  }
  normal.diagonal().array() += ridge * std::max(normal.trace(), 1e-300);
  const Eigen::LLT<MatR> llt(normal);
  if (llt.info() != Eigen::Success) return false;
  for (int k = 0; k < p; ++k) {  // b_k^T = L^-1 (w_k a_k)^T
    Eigen::Map<RowR> bk(rows_b + static_cast<Eigen::Index>(k) * R);
    bk = entries[k].weight * Eigen::Map<const RowR>(a.data() + static_cast<Eigen::Index>(entries[k].index) * R);
    llt.matrixL().solveInPlace(bk.transpose());
  }
  VecW v;
  for (int l = 0; l < R; ++l) v(l) = shape[l];
  if constexpr (W > R) v(R) = 1.0;
  const MatW vv = v * v.transpose();
  for (int ka = 0; ka < p; ++ka) {
    const auto& ea = entries[ka];
    Eigen::Map<VecW>(gradient + static_cast<Eigen::Index>(ea.index) * W) -= (ea.weight * residual[ka]) * v;
    const Eigen::Map<const RowR> ba(rows_b + static_cast<Eigen::Index>(ka) * R);
    for (int kb = ka; kb < p; ++kb) {
      const auto& eb = entries[kb];
      const double projector = (ka == kb ? 1.0 : 0.0) - ba.dot(Eigen::Map<const RowR>(rows_b + static_cast<Eigen::Index>(kb) * R));
      Eigen::Map<MatW, 0, Eigen::OuterStride<>> block(
          h + static_cast<Eigen::Index>(eb.index) * W * stride + static_cast<Eigen::Index>(ea.index) * W,
          Eigen::OuterStride<>(stride));
      block.noalias() += (ea.weight * eb.weight * projector) * vv;
    }
  }
  return true;
}

}  // namespace

int LowRankProblem::ObservedCount() const { return static_cast<int>((weights.array() > 0.0).count()); }

Status LowRankProblem::Validate() const {
  if (rank < 1) return InvalidArgument("rank must be at least 1");
  if (values.rows() != weights.rows() || values.cols() != weights.cols()) {
    return InvalidArgument("values and weights differ in size");
  }
  if (values.rows() <= rank || values.cols() <= rank) {
    return InvalidArgument("a " + std::to_string(values.rows()) + "x" + std::to_string(values.cols()) +
                           " matrix is too small for rank " + std::to_string(rank));
  }
  const int per_row = rank + (affine ? 1 : 0);
  for (int i = 0; i < rows(); ++i) {
    int seen = 0;
    for (int j = 0; j < cols(); ++j) {
      const double w = weights(i, j);
      if (!(w >= 0.0) || !std::isfinite(w)) return InvalidArgument("weights must be finite and >= 0");
      if (w > 0.0) {
        if (!std::isfinite(values(i, j))) {
          return InvalidArgument("observed entry (" + std::to_string(i) + ", " + std::to_string(j) +
                                 ") is not finite");
        }
        ++seen;
      }
    }
    if (seen < per_row) {
      return InvalidArgument("row " + std::to_string(i) + " has " + std::to_string(seen) +
                             " observations; at least " + std::to_string(per_row) + " are needed");
    }
  }
  for (int j = 0; j < cols(); ++j) {
    const int seen = static_cast<int>((weights.col(j).array() > 0.0).count());
    if (seen < rank) {
      return InvalidArgument("column " + std::to_string(j) + " has " + std::to_string(seen) +
                             " observations; at least " + std::to_string(rank) + " are needed");
    }
  }
  return Status::Ok();
}

Eigen::MatrixXd LowRankSolution::Reconstruct() const {
  Eigen::MatrixXd x = a * s.transpose();
  if (t.size() > 0) x.colwise() += t;
  return x;
}

const char* TerminationTypeName(TerminationType type) {
  switch (type) {
    case TerminationType::kConvergence: return "convergence";
    case TerminationType::kNoConvergence: return "no convergence";
    case TerminationType::kFailure: return "failure";
  }
  return "unknown";
}

std::string LowRankSummary::BriefReport() const {
  char line[256];
  std::snprintf(line, sizeof line, "%s: %s after %d iterations, cost %.6g -> %.6g, rms %.6f (%d observed), %.3f s",
                solver.c_str(), TerminationTypeName(termination), iterations, initial_cost, final_cost, rms,
                observed, seconds);
  return message.empty() ? std::string(line) : std::string(line) + " (" + message + ")";
}

double WeightedCost(const LowRankProblem& problem, const LowRankSolution& solution) {
  const Eigen::MatrixXd x = solution.Reconstruct();
  double cost = 0.0;
  for (int j = 0; j < problem.cols(); ++j) {
    for (int i = 0; i < problem.rows(); ++i) {
      const double w = problem.weights(i, j);
      if (w > 0.0) cost += w * w * (problem.values(i, j) - x(i, j)) * (problem.values(i, j) - x(i, j));
    }
  }
  return 0.5 * cost;
}

double WeightedRms(const LowRankProblem& problem, const LowRankSolution& solution) {
  const int n = problem.ObservedCount();
  return n > 0 ? std::sqrt(2.0 * WeightedCost(problem, solution) / n) : 0.0;
}

bool VarProOptions::IsValid(std::string* error) const {
  if (max_iterations < 1 || !(function_tolerance >= 0.0) || !(gradient_tolerance >= 0.0) ||
      !(initial_damping > 0.0) || !(column_ridge >= 0.0) || probes < 1 || probe_iterations < 1 ||
      !(probe_growth >= 1.0) || core_row_observations < 0 || !(core_min_count_ratio >= 1.0) ||
      !(core_max_fraction > 0.0 && core_max_fraction <= 1.0)) {
    if (error) *error = "varpro options: iterations and probes must be >= 1, tolerances >= 0, damping > 0, growth >= 1, "
                      "core_row_observations >= 0, core_min_count_ratio >= 1, core_max_fraction in (0, 1]";
    return false;
  }
  return true;
}

VarProSolver::VarProSolver(VarProOptions options) : options_(options) {}

namespace {

// VarProSolver::Solve on an already indexed problem, so that the random starts' probes index it
// once rather than once per probe and round.
LowRankSolution RunVarPro(const VarProOptions& options, const LowRankProblem& problem, const Observations& obs,
                          const LowRankSolution& initial, LowRankSummary* summary) {
  const auto start = Clock::now();
  LowRankSummary s;
  s.solver = "varpro";
  s.observed = obs.count;
  const int m = problem.rows(), n = problem.cols(), r = problem.rank;
  const int width = r + (problem.affine ? 1 : 0);  // columns of U = [A t]
  const int unknowns = m * width;

  LowRankSolution current = initial;
  if (!problem.affine) current.t.resize(0);
  if (current.a.rows() != m || current.a.cols() != r || (problem.affine && current.t.size() != m)) {
    s.message = "initial value has the wrong size";
    if (summary) *summary = s;
    return current;
  }
  Retract(&current.a, problem.affine ? &current.t : nullptr);
  current.s.resize(n, r);

  ColumnWorkspace column_workspace(r);
  RowMajorMatrix a_rows(m, r);
  // Eliminates the shapes for U = [A t]: fills s and the per-entry residuals, returns the cost.
  // Columns seen at most `rank` times are fitted exactly whatever A is (zero residual, no
  // contribution to the Gauss-Newton matrix: most of dino.txt's 2-frame tracks), so inside the
  // iterations (`all_columns` false) they are skipped and their shapes filled in at the end.
  std::vector<double> residual(static_cast<std::size_t>(obs.count), 0.0);
  auto eliminate = [&](const Eigen::MatrixXd& a, const Eigen::VectorXd& t, Eigen::MatrixXd* shapes,
                       std::vector<double>* res, bool all_columns) -> double {
    double cost = 0.0;
    const Eigen::VectorXd* translation = problem.affine ? &t : nullptr;
    const bool fixed_size = r == 3 || r == 4;
    if (fixed_size) a_rows = a;
    Eigen::VectorXd sj(r);
    for (int j = 0; j < n; ++j) {
      const int begin = obs.col_start[static_cast<std::size_t>(j)];
      if (!all_columns && obs.ColumnCount(j) <= r) continue;
      double* out = res->data() + begin;
      bool solved = false;
      if (fixed_size) {
        double shape[4];
        solved = r == 3 ? EliminateColumnFixed<3>(obs, j, a_rows, translation, options.column_ridge, shape, out, &cost)
                        : EliminateColumnFixed<4>(obs, j, a_rows, translation, options.column_ridge, shape, out, &cost);
        if (solved) {
          for (int l = 0; l < r; ++l) (*shapes)(j, l) = shape[l];
        }
      } else if ((solved = SolveColumn(obs, j, a, translation, options.column_ridge, &sj, nullptr, &column_workspace))) {
        shapes->row(j) = sj.transpose();
        for (int k = begin; k < obs.col_start[static_cast<std::size_t>(j) + 1]; ++k) {
          const auto& e = obs.by_col[static_cast<std::size_t>(k)];
          const double rk = e.weight * (e.value - a.row(e.index).dot(sj) - (translation ? t(e.index) : 0.0));
          out[k - begin] = rk;
          cost += rk * rk;
        }
      }
      if (!solved) return std::numeric_limits<double>::infinity();
    }
    return 0.5 * cost;
  };

  // All columns once, so that every shape is defined even if the solve stops here.
  double cost = eliminate(current.a, current.t, &current.s, &residual, true);
  s.initial_cost = cost;
  if (!std::isfinite(cost)) {
    s.message = "a column's least squares is singular at the initial value";
    s.seconds = SecondsSince(start);
    if (summary) *summary = s;
    return current;
  }

  Eigen::MatrixXd hessian(unknowns, unknowns);
  Eigen::VectorXd gradient(unknowns);
  Eigen::MatrixXd trial_shapes(n, r), trial_a;
  Eigen::VectorXd trial_t;
  std::vector<double> trial_residual(residual.size());
  double lambda = -1.0;
  s.termination = TerminationType::kNoConvergence;
  // Work space reused by every column (no allocation in the loops).
  Eigen::MatrixXd work_a(m, r), work_normal(r, r), inverse_normal(r, r), vv(width, width);
  RowMajorMatrix work_b(m, r);  // row-major: the kernels read rows of B as contiguous doubles
  RowMajorMatrix current_rows(m, r);
  Eigen::LLT<Eigen::MatrixXd> normal_llt(r);
  Eigen::VectorXd v(width);
  for (s.iterations = 0; s.iterations < options.max_iterations;) {
    // Gauss-Newton matrix of the RW2 Jacobian J_j = -P_j W_j (v_j^T (x) I): per column, the
    // projector P_j = I - A_j (A_j^T A_j)^-1 A_j^T onto the complement of the weighted rows of A.
    hessian.setZero();
    gradient.setZero();
    const bool full = options.jacobian == VarProJacobian::kGolubPereyra;
    const bool fixed_size = !full && (r == 3 || r == 4);
    if (fixed_size) current_rows = current.a;
    double* h = hessian.data();
    const Eigen::Index stride = hessian.rows();
    for (int j = 0; j < n; ++j) {
      const int begin = obs.col_start[static_cast<std::size_t>(j)];
      const int p = obs.ColumnCount(j);
      // A column seen no more than `rank` times is fitted exactly whatever A is: its projector,
      // residual and so its whole contribution vanish (most of dino.txt's 2-frame tracks).
      if (p <= r) continue;
      if (fixed_size) {
        const Observations::Entry* entries = obs.by_col.data() + begin;
        const double* column_residual = residual.data() + begin;
        double shape[4];
        for (int l = 0; l < r; ++l) shape[l] = current.s(j, l);
        bool ok = false;
        if (r == 3 && problem.affine) {
          ok = AddColumnGaussNewtonFixed<3, 4>(entries, p, column_residual, current_rows, shape, options.column_ridge, h, stride, gradient.data(), work_b.data());
        } else if (r == 3) {
          ok = AddColumnGaussNewtonFixed<3, 3>(entries, p, column_residual, current_rows, shape, options.column_ridge, h, stride, gradient.data(), work_b.data());
        } else if (problem.affine) {
          ok = AddColumnGaussNewtonFixed<4, 5>(entries, p, column_residual, current_rows, shape, options.column_ridge, h, stride, gradient.data(), work_b.data());
        } else {
          ok = AddColumnGaussNewtonFixed<4, 4>(entries, p, column_residual, current_rows, shape, options.column_ridge, h, stride, gradient.data(), work_b.data());
        }
        if (ok) continue;
        // A singular column: the generic code below handles it as it always did.
      }
      auto rows_a = work_a.topRows(p);
      for (int k = 0; k < p; ++k) {
        const auto& e = obs.by_col[static_cast<std::size_t>(begin + k)];
        rows_a.row(k) = e.weight * current.a.row(e.index);
      }
      // Small dense work by hand: at r = 3 or 4 Eigen's dynamic GEMM and triangular-solve
      // dispatch cost more than the arithmetic.
      Eigen::MatrixXd& normal = work_normal;
      normal.setZero();
      for (int k = 0; k < p; ++k) {
        for (int l = 0; l < r; ++l) {
          const double al = rows_a(k, l);
          for (int i = 0; i <= l; ++i) normal(i, l) += al * rows_a(k, i);
        }
      }
      normal.triangularView<Eigen::StrictlyLower>() = normal.transpose();
      normal.diagonal().array() += options.column_ridge * std::max(normal.trace(), 1e-300);
      normal_llt.compute(normal);
      // P_j = I - B B^T with B = A_j L^-T (A_j^T A_j = L L^T): rows of B are enough, no p x p
      // matrix. Each row solves L b^T = a^T by forward substitution.
      const Eigen::MatrixXd& lower = normal_llt.matrixLLT();
      auto rows_b = work_b.topRows(p);
      for (int k = 0; k < p; ++k) {
        for (int l = 0; l < r; ++l) {
          double value = rows_a(k, l);
          for (int i = 0; i < l; ++i) value -= lower(l, i) * rows_b(k, i);
          rows_b(k, l) = value / lower(l, l);
        }
      }
      // The full Golub-Pereyra Jacobian adds K_j = -(A_j^+)^T dA_j^T r_j, whose columns lie in
      // range(A_j), orthogonal to the RW2 part; its Gauss-Newton matrix is the Kronecker product
      // of (w r)(w r)^T with (A_j^T A_j)^-1 on the A columns (t does not enter A_j).
      if (full) inverse_normal = normal_llt.solve(Eigen::MatrixXd::Identity(r, r));
      v.head(r) = current.s.row(j).transpose();
      if (problem.affine) v(r) = 1.0;
      vv.noalias() = v * v.transpose();
      // Other ranks, the full Jacobian or a singular column: the upper triangle only (rows
      // ia <= ib), with raw loops: Eigen's dynamic block expressions cost more than the 16
      // multiply-adds.
      for (int ka = 0; ka < p; ++ka) {
        const auto& ea = obs.by_col[static_cast<std::size_t>(begin + ka)];
        gradient.segment(ea.index * width, width) -= ea.weight * residual[static_cast<std::size_t>(begin + ka)] * v;
        for (int kb = 0; kb < p; ++kb) {
          const auto& eb = obs.by_col[static_cast<std::size_t>(begin + kb)];
          if (eb.index < ea.index) continue;
          const double projector = (ka == kb ? 1.0 : 0.0) - rows_b.row(ka).dot(rows_b.row(kb));
          const double c = ea.weight * eb.weight * projector;
          const double rr = full ? ea.weight * residual[static_cast<std::size_t>(begin + ka)] * eb.weight *
                                       residual[static_cast<std::size_t>(begin + kb)]
                                 : 0.0;
          for (int l = 0; l < width; ++l) {
            double* column = h + static_cast<Eigen::Index>(eb.index * width + l) * stride + ea.index * width;
            for (int k = 0; k < width; ++k) column[k] += c * vv(k, l);
            if (full && l < r) {
              for (int k = 0; k < r; ++k) column[k] += rr * inverse_normal(k, l);
            }
          }
        }
      }
    }
    // Mirror the upper triangle (blocks with ia < ib were accumulated above the diagonal; the
    // diagonal blocks ia == ib are complete and symmetric).
    hessian.triangularView<Eigen::StrictlyLower>() = hessian.transpose();
    if (gradient.lpNorm<Eigen::Infinity>() <= options.gradient_tolerance * std::max(cost, 1e-300)) {
      s.termination = TerminationType::kConvergence;
      s.message = "gradient tolerance reached";
      break;
    }
    const double mean_diagonal = std::max(hessian.diagonal().mean(), 1e-300);
    if (lambda < 0.0) lambda = options.initial_damping * mean_diagonal;

    // Damped steps until one reduces the cost.
    bool accepted = false;
    while (s.iterations < options.max_iterations) {
      ++s.iterations;
      Eigen::MatrixXd damped = hessian;
      damped.diagonal().array() += lambda;
      const Eigen::LLT<Eigen::MatrixXd> llt(damped);
      if (llt.info() != Eigen::Success) {
        lambda *= 10.0;
        continue;
      }
      const Eigen::VectorXd step = llt.solve(-gradient);
      trial_a = current.a;
      trial_t = current.t;
      for (int i = 0; i < m; ++i) {
        trial_a.row(i) += step.segment(i * width, r).transpose();
        if (problem.affine) trial_t(i) += step(i * width + r);
      }
      Retract(&trial_a, problem.affine ? &trial_t : nullptr);
      const double trial_cost = eliminate(trial_a, trial_t, &trial_shapes, &trial_residual, false);
      if (trial_cost < cost) {
        const double decrease = (cost - trial_cost) / std::max(cost, 1e-300);
        current.a.swap(trial_a);
        current.t.swap(trial_t);
        current.s.swap(trial_shapes);  // rows of exactly fitted columns are filled in at the end
        residual.swap(trial_residual);
        cost = trial_cost;
        lambda = std::max(lambda * options.damping_decrease, 1e-15 * mean_diagonal);
        accepted = true;
        if (decrease < options.function_tolerance) {
          s.termination = TerminationType::kConvergence;
          s.message = "function tolerance reached";
        }
        break;
      }
      lambda *= options.damping_increase;
      if (lambda > 1e20 * mean_diagonal) {
        s.termination = TerminationType::kConvergence;
        s.message = "no step reduces the cost (damping limit)";
        break;
      }
    }
    if (!accepted || s.termination == TerminationType::kConvergence) break;
  }
  if (s.termination == TerminationType::kNoConvergence) s.message = "iteration limit reached";
  // Every column's shape (the exactly fitted ones were skipped inside the iterations).
  cost = eliminate(current.a, current.t, &current.s, &residual, true);
  s.final_cost = cost;
  s.rms = obs.count > 0 ? std::sqrt(2.0 * cost / obs.count) : 0.0;
  s.seconds = SecondsSince(start);
  if (summary) *summary = s;
  return current;
}

}  // namespace

LowRankSolution VarProSolver::Solve(const LowRankProblem& problem, const LowRankSolution& initial,
                                    LowRankSummary* summary) const {
  return RunVarPro(options_, problem, Observations(problem), initial, summary);
}

bool AlternationOptions::IsValid(std::string* error) const {
  if (max_iterations < 1 || !(function_tolerance >= 0.0)) {
    if (error) *error = "alternation options: iterations must be >= 1 and the tolerance >= 0";
    return false;
  }
  return true;
}

AlternationSolver::AlternationSolver(AlternationOptions options) : options_(options) {}

LowRankSolution AlternationSolver::Solve(const LowRankProblem& problem, LowRankSummary* summary) const {
  const auto start = Clock::now();
  LowRankSummary s;
  s.solver = "alternation";
  const Observations obs(problem);
  s.observed = obs.count;
  const int m = problem.rows(), n = problem.cols(), r = problem.rank;
  const int width = r + (problem.affine ? 1 : 0);
  LowRankSolution x = RandomInitialization(problem, options_.seed);
  x.s = Eigen::MatrixXd::Zero(n, r);
  std::mt19937_64 rng(options_.seed ^ 0xA17E7ULL);
  std::normal_distribution<double> gauss;
  for (int j = 0; j < n; ++j) {
    for (int k = 0; k < r; ++k) x.s(j, k) = gauss(rng);
  }

  // Least squares for the marked rows (all when `only` is null) from the marked columns (all
  // when `known` is null); a singular row or column keeps its previous value.
  auto sweep_rows = [&](const std::vector<char>* only, const std::vector<char>* known) {
    Eigen::VectorXd out;
    for (int i = 0; i < m; ++i) {
      if (only && !(*only)[static_cast<std::size_t>(i)]) continue;
      if (!SolveRow(obs, i, x.s, problem.affine, &out, known)) continue;
      x.a.row(i) = out.head(r).transpose();
      if (problem.affine) x.t(i) = out(r);
    }
  };
  auto sweep_cols = [&](const std::vector<char>* only, const std::vector<char>* known) {
    Eigen::VectorXd sj;
    for (int j = 0; j < n; ++j) {
      if (only && !(*only)[static_cast<std::size_t>(j)]) continue;
      if (!SolveColumn(obs, j, x.a, problem.affine ? &x.t : nullptr, 1e-12, &sj, known)) continue;
      x.s.row(j) = sj.transpose();
    }
  };

  if (options_.greedy_initialization) {
    // 3.4.2: a fully observed block, grown greedily from the most observed column: a column is
    // taken when the block's measurement count (rows x columns) grows by keeping only the rows
    // it shares with the block.
    std::vector<int> order(static_cast<std::size_t>(n));
    std::iota(order.begin(), order.end(), 0);
    std::stable_sort(order.begin(), order.end(), [&](int a, int b) { return obs.ColumnCount(a) > obs.ColumnCount(b); });
    std::vector<char> in_rows(static_cast<std::size_t>(m), 0), block_cols(static_cast<std::size_t>(n), 0);
    for (int k = obs.col_start[static_cast<std::size_t>(order[0])]; k < obs.col_start[static_cast<std::size_t>(order[0]) + 1]; ++k) {
      in_rows[static_cast<std::size_t>(obs.by_col[static_cast<std::size_t>(k)].index)] = 1;
    }
    block_cols[static_cast<std::size_t>(order[0])] = 1;
    long block_rows = obs.ColumnCount(order[0]), block_count = 1;
    std::vector<char> shared(static_cast<std::size_t>(m));
    for (std::size_t c = 1; c < order.size(); ++c) {
      const int j = order[c];
      std::fill(shared.begin(), shared.end(), 0);
      long common = 0;
      for (int k = obs.col_start[static_cast<std::size_t>(j)]; k < obs.col_start[static_cast<std::size_t>(j) + 1]; ++k) {
        const int i = obs.by_col[static_cast<std::size_t>(k)].index;
        if (in_rows[static_cast<std::size_t>(i)]) {
          shared[static_cast<std::size_t>(i)] = 1;
          ++common;
        }
      }
      if (common >= width + 1 && common * (block_count + 1) > block_rows * block_count) {
        in_rows.swap(shared);
        block_rows = common;
        ++block_count;
        block_cols[static_cast<std::size_t>(j)] = 1;
      }
    }
    // Only the block's own entries: solve it by alternation from the random start.
    if (block_rows > width && block_count > r) {
      for (int it = 0; it < 50; ++it) {
        sweep_rows(&in_rows, &block_cols);
        sweep_cols(&block_cols, &in_rows);
      }
      // Extend one row or column at a time (in batches of all that have become determined).
      std::vector<char> rows_known = in_rows, cols_known = block_cols;
      bool progress = true;
      while (progress) {
        progress = false;
        std::vector<char> new_rows(static_cast<std::size_t>(m), 0), new_cols(static_cast<std::size_t>(n), 0);
        for (int i = 0; i < m; ++i) {
          if (rows_known[static_cast<std::size_t>(i)]) continue;
          int known = 0;
          for (int k = obs.row_start[static_cast<std::size_t>(i)]; k < obs.row_start[static_cast<std::size_t>(i) + 1]; ++k) {
            known += cols_known[static_cast<std::size_t>(obs.by_row[static_cast<std::size_t>(k)].index)];
          }
          if (known >= width + 1) new_rows[static_cast<std::size_t>(i)] = 1;
        }
        if (std::count(new_rows.begin(), new_rows.end(), 1) > 0) {
          sweep_rows(&new_rows, &cols_known);
          for (int i = 0; i < m; ++i) rows_known[static_cast<std::size_t>(i)] |= new_rows[static_cast<std::size_t>(i)];
          progress = true;
        }
        for (int j = 0; j < n; ++j) {
          if (cols_known[static_cast<std::size_t>(j)]) continue;
          int known = 0;
          for (int k = obs.col_start[static_cast<std::size_t>(j)]; k < obs.col_start[static_cast<std::size_t>(j) + 1]; ++k) {
            known += rows_known[static_cast<std::size_t>(obs.by_col[static_cast<std::size_t>(k)].index)];
          }
          if (known >= r) new_cols[static_cast<std::size_t>(j)] = 1;
        }
        if (std::count(new_cols.begin(), new_cols.end(), 1) > 0) {
          sweep_cols(&new_cols, &rows_known);
          for (int j = 0; j < n; ++j) cols_known[static_cast<std::size_t>(j)] |= new_cols[static_cast<std::size_t>(j)];
          progress = true;
        }
      }
      const long unreached = std::count(rows_known.begin(), rows_known.end(), 0) +
                             std::count(cols_known.begin(), cols_known.end(), 0);
      if (unreached > 0) s.message = std::to_string(unreached) + " rows/columns not reached by the extension";
    } else {
      s.message = "no fully observed initial block; started from random values";
    }
  }

  double cost = WeightedCost(problem, x);
  s.initial_cost = cost;
  s.termination = TerminationType::kNoConvergence;
  // An exact fit (cost at rounding level relative to the data) has converged too, even though
  // its relative decrease is noise.
  double data_energy = 0.0;
  for (const auto& e : obs.by_col) data_energy += 0.5 * e.weight * e.weight * e.value * e.value;
  const double exact = 1e-16 * std::max(data_energy, 1e-300);  // residuals ~1e-8 of the data
  for (s.iterations = 0; s.iterations < options_.max_iterations;) {
    ++s.iterations;
    sweep_rows(nullptr, nullptr);
    sweep_cols(nullptr, nullptr);
    const double next = WeightedCost(problem, x);
    const double decrease = (cost - next) / std::max(cost, 1e-300);
    cost = next;
    if (cost <= exact || (decrease >= 0.0 && decrease < options_.function_tolerance)) {
      s.termination = TerminationType::kConvergence;
      break;
    }
  }
  if (!std::isfinite(cost)) s.termination = TerminationType::kFailure;
  s.final_cost = cost;
  s.rms = obs.count > 0 ? std::sqrt(2.0 * cost / obs.count) : 0.0;
  s.seconds = SecondsSince(start);
  if (summary) *summary = s;
  return x;
}

LowRankSolution RandomInitialization(const LowRankProblem& problem, std::uint64_t seed) {
  std::mt19937_64 rng(seed * 0x9E3779B97F4A7C15ULL + 7);
  std::normal_distribution<double> gauss;
  LowRankSolution x;
  x.a.resize(problem.rows(), problem.rank);
  for (int k = 0; k < problem.rank; ++k) {
    for (int i = 0; i < problem.rows(); ++i) x.a(i, k) = gauss(rng);
  }
  Eigen::VectorXd means(problem.rows());
  for (int i = 0; i < problem.rows(); ++i) {
    double sum = 0.0, weight = 0.0;
    for (int j = 0; j < problem.cols(); ++j) {
      const double w = problem.weights(i, j);
      if (w > 0.0) {
        sum += w * w * problem.values(i, j);
        weight += w * w;
      }
    }
    means(i) = weight > 0.0 ? sum / weight : 0.0;
  }
  if (problem.affine) {
    x.t = means;
  } else {
    x.a.col(problem.rank - 1) = means;
  }
  return x;
}

namespace {

// Successive halving over `options.probes` random initial values (VarProOptions::probes), then
// the survivor run to convergence. Adds the iterations to *iterations; *initial_cost gets the
// first probe's initial cost.
LowRankSolution SolveByHalving(const LowRankProblem& problem, const Observations& obs, const VarProOptions& options,
                               std::uint64_t seed, int* iterations, double* initial_cost, LowRankSummary* final) {
  struct Candidate {
    LowRankSolution x;
    double cost;
  };
  std::vector<Candidate> candidates;
  const int probes = std::max(1, options.probes);
  for (int q = 0; q < probes; ++q) {
    // Probe 0 is the start's own initial value, so probes = 1 is plain VarPro from `seed`.
    const std::uint64_t probe_seed = q == 0 ? seed : seed * 1000003ULL + static_cast<std::uint64_t>(q) + 0x51ULL;
    candidates.push_back({RandomInitialization(problem, probe_seed), 0.0});
  }
  VarProOptions probe_options = options;
  double budget = std::max(1, options.probe_iterations);
  while (candidates.size() > 1) {
    probe_options.max_iterations = static_cast<int>(budget);
    budget *= std::max(1.0, options.probe_growth);
    for (Candidate& c : candidates) {
      LowRankSummary s;
      c.x = RunVarPro(probe_options, problem, obs, c.x, &s);
      c.cost = s.IsSolutionUsable() ? s.final_cost : std::numeric_limits<double>::infinity();
      *iterations += s.iterations;
      if (*initial_cost < 0.0) *initial_cost = s.initial_cost;
    }
    std::stable_sort(candidates.begin(), candidates.end(),
                     [](const Candidate& a, const Candidate& b) { return a.cost < b.cost; });
    candidates.resize(candidates.size() / 2);
  }
  LowRankSolution x = RunVarPro(options, problem, obs, candidates.front().x, final);
  if (*initial_cost < 0.0) *initial_cost = final->initial_cost;
  *iterations += final->iterations;
  return x;
}

}  // namespace

std::vector<int> CoreColumns(const LowRankProblem& problem, const VarProOptions& options) {
  const int m = problem.rows(), n = problem.cols();
  std::vector<int> all(static_cast<std::size_t>(n));
  std::iota(all.begin(), all.end(), 0);
  if (!options.use_core || n == 0) return all;
  const int width = problem.rank + (problem.affine ? 1 : 0);
  const int needed = options.core_row_observations > 0 ? options.core_row_observations : 4 * width;
  std::vector<int> count(static_cast<std::size_t>(n), 0);
  for (int j = 0; j < n; ++j) count[static_cast<std::size_t>(j)] = static_cast<int>((problem.weights.col(j).array() > 0.0).count());
  std::vector<int> order = all;
  std::stable_sort(order.begin(), order.end(), [&](int a, int b) { return count[static_cast<std::size_t>(a)] > count[static_cast<std::size_t>(b)]; });
  // Add columns from the most seen down, a whole count at a time, until every row has enough.
  std::vector<int> row_seen(static_cast<std::size_t>(m), 0);
  int rows_short = needed > 0 ? m : 0;
  std::size_t taken = 0;
  while (taken < order.size() && rows_short > 0) {
    const int level = count[static_cast<std::size_t>(order[taken])];
    while (taken < order.size() && count[static_cast<std::size_t>(order[taken])] == level) {
      const int j = order[taken++];
      for (int i = 0; i < m; ++i) {
        if (problem.weights(i, j) > 0.0 && ++row_seen[static_cast<std::size_t>(i)] == needed) --rows_short;
      }
    }
  }
  if (rows_short > 0 || static_cast<double>(taken) >= options.core_max_fraction * n) return all;
  const int median_count = count[static_cast<std::size_t>(order[order.size() / 2])];
  const int core_least = count[static_cast<std::size_t>(order[taken - 1])];
  if (core_least < options.core_min_count_ratio * median_count) return all;
  std::vector<int> core(order.begin(), order.begin() + static_cast<std::ptrdiff_t>(taken));
  std::sort(core.begin(), core.end());
  return core;
}

LowRankSolution SolveFromRandomStart(const LowRankProblem& problem, const VarProOptions& options, std::uint64_t seed,
                                     LowRankSummary* summary) {
  const auto start = Clock::now();
  const Observations obs(problem);
  int iterations = 0;
  double initial_cost = -1.0;
  LowRankSummary s;
  LowRankSolution x;
  const std::vector<int> core = CoreColumns(problem, options);
  std::string core_note;
  if (static_cast<int>(core.size()) < problem.cols()) {
    LowRankProblem sub;
    sub.rank = problem.rank;
    sub.affine = problem.affine;
    sub.values.resize(problem.rows(), static_cast<Eigen::Index>(core.size()));
    sub.weights.resize(problem.rows(), static_cast<Eigen::Index>(core.size()));
    for (std::size_t k = 0; k < core.size(); ++k) {
      sub.values.col(static_cast<Eigen::Index>(k)) = problem.values.col(core[k]);
      sub.weights.col(static_cast<Eigen::Index>(k)) = problem.weights.col(core[k]);
    }
    LowRankSummary core_summary;
    double core_initial = -1.0;
    const LowRankSolution core_x = SolveByHalving(sub, Observations(sub), options, seed, &iterations, &core_initial, &core_summary);
    x = RunVarPro(options, problem, obs, core_x, &s);
    iterations += s.iterations;
    initial_cost = s.initial_cost;  // the whole matrix's cost at the core's motion
    char note[96];
    std::snprintf(note, sizeof note, "core of %zu columns first, rms %.6f", core.size(), core_summary.rms);
    core_note = note;
  } else {
    x = SolveByHalving(problem, obs, options, seed, &iterations, &initial_cost, &s);
  }
  s.iterations = iterations;
  if (initial_cost >= 0.0) s.initial_cost = initial_cost;
  if (options.probes > 1) s.message += " (best of " + std::to_string(options.probes) + " probes)";
  if (!core_note.empty()) s.message += " (" + core_note + ")";
  s.seconds = SecondsSince(start);
  if (summary) *summary = s;
  return x;
}

int MultiStartResult::CountReaching(double reference, double tolerance) const {
  if (reference <= 0.0) reference = best_summary.rms;
  return static_cast<int>(std::count_if(starts.begin(), starts.end(), [&](const LowRankSummary& s) {
    return s.IsSolutionUsable() && s.rms <= reference + tolerance;
  }));
}

MultiStartResult SolveFromRandomStarts(const LowRankProblem& problem, const VarProOptions& options, int starts,
                                       std::uint64_t seed) {
  MultiStartResult result;
  for (int k = 0; k < starts; ++k) {
    LowRankSummary summary;
    LowRankSolution x = SolveFromRandomStart(problem, options, seed + static_cast<std::uint64_t>(k), &summary);
    if (result.starts.empty() || (summary.IsSolutionUsable() && summary.final_cost < result.best_summary.final_cost)) {
      result.best = std::move(x);
      result.best_summary = summary;
    }
    result.starts.push_back(summary);
  }
  return result;
}

}  // namespace parasight::reconstruction
