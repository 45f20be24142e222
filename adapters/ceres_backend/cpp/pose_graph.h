// Pose graphs for rbench's Ceres helper: the g2o reader, the edge residuals and the
// right-perturbation pose manifolds.
//
// Poses are stored in rbench's order: SE(2) [x, y, theta], SE(3) [x, y, z, qx, qy, qz, qw]
// (Eigen's quaternion coefficient order, so a pose's last four doubles map onto an
// Eigen::Quaternion).
//
// Residuals of an edge i -> j with measurement Z, E = Z^-1 Xi^-1 Xj (g2o's EdgeSE2 /
// EdgeSE3::computeError):
//   "g2o": SE(2) the plain (x, y, theta) of E, theta wrapped to (-pi, pi];
//          SE(3) [translation of E; vector part of E's unit quaternion with w >= 0].
//          The g2o file's information applies to this residual as written.
//   "log": rbench's r = Log(E) (translation first), with the file information converted
//          to it exactly as rbench.graph.io.parametrization.to_tangent does (SE(3): the rotation
//          block times 1/4, the cross block times 1/2; SE(2) unchanged).
// The cost function returns the whitened residual f = U r with U = L^T upper triangular,
// Omega = L L^T, so s = |f|^2 = r^T Omega r = x^2.
//
// Manifolds: X (+) delta = X Exp(delta) with the exact SE(2) / SE(3) exponential and the
// tangent ordered translation first (the NumPy engine's retraction).  Ceres 2.1's own
// QuaternionManifold and EigenQuaternionManifold are left perturbations
// (Plus(q, d) = [cos|d|, sin|d| d/|d|] (x) q, manifold.h), so they are not used.
#pragma once

#include <ceres/jet.h>
#include <ceres/manifold.h>

#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cerrno>
#include <cmath>
#include <fstream>
#include <map>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

namespace rbench {

// An input error; what() is "path:line: message" (or "path: message").
class InputError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct Edge {
  int i = 0, j = 0;            // vertex indices (file order of the vertex lines)
  double z[7] = {0, 0, 0, 0, 0, 0, 1};
  Eigen::Matrix<double, 6, 6> info = Eigen::Matrix<double, 6, 6>::Zero();  // file's
  int line = 0;
};

struct PoseGraph {
  int dim = 0;                            // 2 or 3
  std::vector<long long> ids;             // file order of the vertex lines
  std::vector<std::vector<double>> poses; // 3 or 7 doubles each (stable addresses)
  std::vector<Edge> edges;                // file order
  std::vector<long long> fixed_ids;       // FIX lines
  int pose_size() const { return dim == 2 ? 3 : 7; }
  int tangent_size() const { return dim == 2 ? 3 : 6; }
};

namespace detail {

inline std::string Where(const std::string& path, int line) {
  return path + ":" + std::to_string(line) + ": ";
}

inline double ParseDouble(const std::string& path, int line, const std::string& tok,
                          const std::string& what) {
  errno = 0;
  char* end = nullptr;
  const double v = std::strtod(tok.c_str(), &end);
  if (end == tok.c_str() || *end != '\0' || errno == ERANGE) {
    throw InputError(Where(path, line) + what + ": '" + tok + "' is not a number");
  }
  if (!std::isfinite(v)) {
    throw InputError(Where(path, line) + what + ": '" + tok + "' is not finite");
  }
  return v;
}

inline long long ParseId(const std::string& path, int line, const std::string& tok,
                         const std::string& what) {
  errno = 0;
  char* end = nullptr;
  const long long v = std::strtoll(tok.c_str(), &end, 10);
  if (end == tok.c_str() || *end != '\0' || errno == ERANGE) {
    throw InputError(Where(path, line) + what + ": '" + tok + "' is not an integer id");
  }
  return v;
}

}  // namespace detail

// Reads VERTEX_SE2 / EDGE_SE2 or VERTEX_SE3:QUAT / EDGE_SE3:QUAT lines and FIX lines.
// Blank lines and '#' comments are skipped; anything else is an error naming the line.
inline PoseGraph ReadG2o(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw InputError(path + ": cannot be opened");
  PoseGraph g;
  std::map<long long, int> index;
  struct PendingEdge {
    long long a, b;
    Edge e;
  };
  std::vector<PendingEdge> pending;
  std::string raw;
  int line = 0;
  auto set_dim = [&](int d, const std::string& tag) {
    if (g.dim == 0) g.dim = d;
    if (g.dim != d) {
      throw InputError(detail::Where(path, line) + tag + " in a " +
                       std::to_string(g.dim) + "D graph (2D and 3D tags are mixed)");
    }
  };
  while (std::getline(in, raw)) {
    ++line;
    if (!raw.empty() && raw.back() == '\r') raw.pop_back();
    std::istringstream ss(raw);
    std::string tag;
    if (!(ss >> tag) || tag[0] == '#') continue;
    std::vector<std::string> f;
    for (std::string t; ss >> t;) f.push_back(t);
    auto need = [&](size_t n) {
      if (f.size() != n) {
        throw InputError(detail::Where(path, line) + tag + " needs " + std::to_string(n) +
                         " fields, got " + std::to_string(f.size()));
      }
    };
    auto num = [&](size_t k) {
      return detail::ParseDouble(path, line, f[k], tag + " field " + std::to_string(k + 1));
    };
    if (tag == "VERTEX_SE2" || tag == "VERTEX_SE3:QUAT") {
      const int d = tag == "VERTEX_SE2" ? 2 : 3;
      set_dim(d, tag);
      const size_t p = d == 2 ? 3 : 7;
      need(1 + p);
      const long long id = detail::ParseId(path, line, f[0], tag + " id");
      if (index.count(id)) {
        throw InputError(detail::Where(path, line) + "vertex " + std::to_string(id) +
                         " defined twice");
      }
      std::vector<double> x(p);
      for (size_t k = 0; k < p; ++k) x[k] = num(1 + k);
      if (d == 3) {
        Eigen::Map<Eigen::Vector4d> q(x.data() + 3);
        const double n = q.norm();
        if (!(n > 1e-12)) {
          throw InputError(detail::Where(path, line) + "vertex quaternion has zero norm");
        }
        q /= n;
      }
      index[id] = static_cast<int>(g.ids.size());
      g.ids.push_back(id);
      g.poses.push_back(std::move(x));
    } else if (tag == "EDGE_SE2" || tag == "EDGE_SE3:QUAT") {
      const int d = tag == "EDGE_SE2" ? 2 : 3;
      set_dim(d, tag);
      const int p = d == 2 ? 3 : 7, t = d == 2 ? 3 : 6;
      need(2 + p + t * (t + 1) / 2);
      PendingEdge pe;
      pe.a = detail::ParseId(path, line, f[0], tag + " first id");
      pe.b = detail::ParseId(path, line, f[1], tag + " second id");
      if (pe.a == pe.b) {
        throw InputError(detail::Where(path, line) + tag + " from vertex " +
                         std::to_string(pe.a) + " to itself (priors are not supported)");
      }
      pe.e.line = line;
      for (int k = 0; k < p; ++k) pe.e.z[k] = num(2 + k);
      if (d == 2) pe.e.z[3] = pe.e.z[4] = pe.e.z[5] = 0.0, pe.e.z[6] = 1.0;
      if (d == 3) {
        Eigen::Map<Eigen::Vector4d> q(pe.e.z + 3);
        const double n = q.norm();
        if (!(n > 1e-12)) {
          throw InputError(detail::Where(path, line) + "edge quaternion has zero norm");
        }
        q /= n;  // as g2o's EdgeSE3::read does
      }
      size_t k = 2 + p;
      for (int r = 0; r < t; ++r) {
        for (int c = r; c < t; ++c) {
          pe.e.info(r, c) = pe.e.info(c, r) = num(k++);
        }
      }
      Eigen::LLT<Eigen::MatrixXd> llt(pe.e.info.topLeftCorner(t, t));
      if (llt.info() != Eigen::Success) {
        throw InputError(detail::Where(path, line) +
                         "information matrix is not positive definite");
      }
      pending.push_back(pe);
    } else if (tag == "FIX") {
      if (f.empty()) throw InputError(detail::Where(path, line) + "FIX needs a vertex id");
      for (const auto& tok : f) g.fixed_ids.push_back(detail::ParseId(path, line, tok, "FIX"));
    } else {
      throw InputError(detail::Where(path, line) + "unsupported tag '" + tag +
                       "' (the helper reads VERTEX_SE2/EDGE_SE2, VERTEX_SE3:QUAT/"
                       "EDGE_SE3:QUAT and FIX)");
    }
  }
  if (in.bad()) throw InputError(path + ": read error");
  if (g.ids.empty()) throw InputError(path + ": no vertex lines");
  for (auto& pe : pending) {
    auto ia = index.find(pe.a), ib = index.find(pe.b);
    if (ia == index.end() || ib == index.end()) {
      const long long missing = ia == index.end() ? pe.a : pe.b;
      throw InputError(detail::Where(path, pe.e.line) + "edge refers to vertex " +
                       std::to_string(missing) + ", which has no VERTEX line");
    }
    pe.e.i = ia->second;
    pe.e.j = ib->second;
    g.edges.push_back(pe.e);
  }
  for (long long id : g.fixed_ids) {
    if (!index.count(id)) {
      throw InputError(path + ": FIX refers to vertex " + std::to_string(id) +
                       ", which does not exist");
    }
  }
  return g;
}

// ------------------------------------------------------------------------- residuals
template <typename T>
inline double Scalar(const T& v) {
  return v.a;  // ceres::Jet
}
template <>
inline double Scalar<double>(const double& v) {
  return v;
}

template <typename T>
inline T WrapAngle(const T& a) {
  using std::atan2;
  using std::cos;
  using std::sin;
  return atan2(sin(a), cos(a));
}

// V(theta)^-1 t for SE(2): [[h, theta/2], [-theta/2, h]] t, h = (theta/2) cot(theta/2).
template <typename T>
inline void Se2VInv(const T& th, const T& tx, const T& ty, T* out) {
  using std::tan;
  const T half = 0.5 * th;
  T h;  // no 1 - cos(theta): it cancels for small angles
  if (std::abs(Scalar(th)) < 1e-4) {
    const T th2 = th * th;
    h = T(1.0) - th2 / 12.0 - th2 * th2 / 720.0;
  } else {
    h = half / tan(half);
  }
  out[0] = h * tx + half * ty;
  out[1] = -half * tx + h * ty;
}

// Rotation vector of a unit quaternion with w >= 0.
template <typename T>
inline Eigen::Matrix<T, 3, 1> QuatLog(const Eigen::Quaternion<T>& q) {
  using std::atan2;
  using std::sqrt;
  const Eigen::Matrix<T, 3, 1> v = q.vec();
  const T vv = v.squaredNorm();
  if (Scalar(vv) < 1e-12) {
    return v * (T(2.0) / q.w() * (T(1.0) - vv / (3.0 * q.w() * q.w())));
  }
  const T n = sqrt(vv);
  return v * (T(2.0) * atan2(n, q.w()) / n);
}

// V(w)^-1 t = t - w x t / 2 + c (w (w.t) - |w|^2 t), c = (1 - (th/2) cot(th/2)) / th^2.
template <typename T>
inline Eigen::Matrix<T, 3, 1> So3VInv(const Eigen::Matrix<T, 3, 1>& w,
                                      const Eigen::Matrix<T, 3, 1>& t) {
  using std::cos;
  using std::sin;
  using std::sqrt;
  const T th2 = w.squaredNorm();
  T c;
  if (Scalar(th2) < 1e-4) {
    c = T(1.0 / 12.0) + th2 / 720.0 + th2 * th2 / 30240.0;
  } else {
    const T half = 0.5 * sqrt(th2);
    c = (T(1.0) - half * cos(half) / sin(half)) / th2;
  }
  return t - 0.5 * w.cross(t) + c * (w * w.dot(t) - th2 * t);
}

// The residual r (unwhitened) of edge Z between poses xi, xj.
template <typename T>
inline void Se2Residual(const T* xi, const T* xj, const double* z, bool log_residual,
                        T* r) {
  using std::cos;
  using std::sin;
  const T ci = cos(xi[2]), si = sin(xi[2]);
  const T dx = xj[0] - xi[0], dy = xj[1] - xi[1];
  const T tx = ci * dx + si * dy - z[0];
  const T ty = -si * dx + ci * dy - z[1];
  const double cz = std::cos(z[2]), sz = std::sin(z[2]);
  const T ex = cz * tx + sz * ty;
  const T ey = -sz * tx + cz * ty;
  const T et = WrapAngle(T(xj[2] - xi[2] - z[2]));
  if (log_residual) {
    Se2VInv(et, ex, ey, r);
  } else {
    r[0] = ex;
    r[1] = ey;
  }
  r[2] = et;
}

template <typename T>
inline void Se3Residual(const T* xi, const T* xj, const double* z, bool log_residual,
                        T* r) {
  using Vec3 = Eigen::Matrix<T, 3, 1>;
  const Eigen::Map<const Vec3> ti(xi), tj(xj);
  const Eigen::Map<const Eigen::Quaternion<T>> qi(xi + 3), qj(xj + 3);
  const Eigen::Quaternion<T> qi_inv = qi.conjugate();
  const Eigen::Quaternion<T> qij = qi_inv * qj;
  const Vec3 tij = qi_inv * (tj - ti);
  const Eigen::Quaternion<T> qz_inv =
      Eigen::Quaterniond(z[6], z[3], z[4], z[5]).conjugate().cast<T>();
  const Vec3 tz = Vec3(T(z[0]), T(z[1]), T(z[2]));
  Eigen::Quaternion<T> qe = qz_inv * qij;
  const Vec3 te = qz_inv * (tij - tz);
  if (Scalar(qe.w()) < 0.0) qe.coeffs() = -qe.coeffs();
  if (log_residual) {
    const Vec3 w = QuatLog(qe);
    const Vec3 rho = So3VInv(w, te);
    for (int k = 0; k < 3; ++k) r[k] = rho[k], r[3 + k] = w[k];
  } else {
    for (int k = 0; k < 3; ++k) r[k] = te[k], r[3 + k] = qe.vec()[k];
  }
}

// The upper-triangular whitening factor U = L^T (Omega = L L^T) of an edge's residual.
inline Eigen::Matrix<double, 6, 6> WhiteningFactor(const Edge& e, int dim, bool log_residual) {
  const int t = dim == 2 ? 3 : 6;
  Eigen::MatrixXd info = e.info.topLeftCorner(t, t);
  if (dim == 3 && log_residual) {  // Omega_log = S Omega_file S, S = diag(1,1,1,.5,.5,.5)
    Eigen::VectorXd s(6);
    s << 1.0, 1.0, 1.0, 0.5, 0.5, 0.5;
    info = s.asDiagonal() * info * s.asDiagonal();
  }
  Eigen::LLT<Eigen::MatrixXd> llt(info);
  Eigen::Matrix<double, 6, 6> U = Eigen::Matrix<double, 6, 6>::Zero();
  U.topLeftCorner(t, t) = llt.matrixU();
  return U;
}

// Whitened residual functor for ceres::AutoDiffCostFunction<EdgeCost<D>, T, P, P>.
template <int Dim>
struct EdgeCost {
  static constexpr int kPose = Dim == 2 ? 3 : 7;
  static constexpr int kTangent = Dim == 2 ? 3 : 6;
  const double* z;
  Eigen::Matrix<double, 6, 6> U;
  bool log_residual;

  template <typename T>
  bool operator()(const T* xi, const T* xj, T* f) const {
    T r[kTangent];
    if constexpr (Dim == 2) {
      Se2Residual(xi, xj, z, log_residual, r);
    } else {
      Se3Residual(xi, xj, z, log_residual, r);
    }
    for (int a = 0; a < kTangent; ++a) {
      f[a] = U(a, a) * r[a];
      for (int b = a + 1; b < kTangent; ++b) f[a] += U(a, b) * r[b];
    }
    return true;
  }
};

// Switchable constraints (Suenderhauf & Protzel, IROS 2012): the whitened residual scaled
// by the switch function, Psi(s) U r, for AutoDiffCostFunction<..., T, P, P, 1>; Psi is
// linear (Psi(s) = s) or the sigmoid 1 / (1 + exp(-s)), as rbench/switchable.py.
template <int Dim>
struct SwitchableEdgeCost {
  static constexpr int kTangent = Dim == 2 ? 3 : 6;
  EdgeCost<Dim> edge;
  bool sigmoid;

  template <typename T>
  bool operator()(const T* xi, const T* xj, const T* s, T* f) const {
    using std::exp;
    edge(xi, xj, f);
    const T psi = sigmoid ? T(1.0) / (T(1.0) + exp(-s[0])) : s[0];
    for (int a = 0; a < kTangent; ++a) f[a] *= psi;
    return true;
  }
};

// The switch prior sqrt(information) (prior - s), for AutoDiffCostFunction<..., 1, 1>.
struct SwitchPriorCost {
  double prior, sqrt_information;

  template <typename T>
  bool operator()(const T* s, T* f) const {
    f[0] = sqrt_information * (T(prior) - s[0]);
    return true;
  }
};

// ------------------------------------------------------------------------- manifolds
// A switch variable's domain [lower, upper] as its retraction: Plus = clamp(s + d), the
// tangent step unclipped (Jacobian 1).  Vertigo's own switches do this
// (VertexSwitchLinear::oplus in g2o, SwitchVariableLinear / SwitchVariableSigmoid::retract
// in GTSAM), and so does rbench's NumPy engine: the trust region's model decrease is the
// unclipped step's, the cost is evaluated at the clipped switch.  (Bounds, Ceres' own
// SetParameterLower/UpperBound, would run a projected line search instead: a different
// algorithm, which lands at other minima for the sigmoid switch.)
class ClampedLineManifold final : public ceres::Manifold {
 public:
  ClampedLineManifold(double lower, double upper) : lower_(lower), upper_(upper) {}
  int AmbientSize() const override { return 1; }
  int TangentSize() const override { return 1; }
  bool Plus(const double* x, const double* d, double* y) const override {
    y[0] = std::min(upper_, std::max(lower_, x[0] + d[0]));
    return true;
  }
  bool PlusJacobian(const double*, double* J) const override {
    J[0] = 1.0;
    return true;
  }
  bool Minus(const double* y, const double* x, double* d) const override {
    d[0] = y[0] - x[0];
    return true;
  }
  bool MinusJacobian(const double*, double* J) const override {
    J[0] = 1.0;
    return true;
  }

 private:
  double lower_, upper_;
};

// SE(2), ambient [x, y, theta], tangent [rho_x, rho_y, phi]:
// Plus = (t + R(theta) V(phi) rho, theta + phi); theta is kept unwrapped in the state (the
// residual wraps it).
class Se2Manifold final : public ceres::Manifold {
 public:
  int AmbientSize() const override { return 3; }
  int TangentSize() const override { return 3; }
  bool Plus(const double* x, const double* d, double* y) const override {
    const double phi = d[2];
    double a, b;  // V = [[a, -b], [b, a]]
    if (std::abs(phi) < 1e-6) {
      a = 1.0 - phi * phi / 6.0;
      b = 0.5 * phi;
    } else {
      const double sh = std::sin(0.5 * phi);
      a = std::sin(phi) / phi;
      b = 2.0 * sh * sh / phi;  // (1 - cos phi) / phi without cancellation
    }
    const double vx = a * d[0] - b * d[1], vy = b * d[0] + a * d[1];
    const double c = std::cos(x[2]), s = std::sin(x[2]);
    y[0] = x[0] + c * vx - s * vy;
    y[1] = x[1] + s * vx + c * vy;
    y[2] = x[2] + phi;
    return true;
  }
  bool PlusJacobian(const double* x, double* J) const override {
    const double c = std::cos(x[2]), s = std::sin(x[2]);
    const double M[9] = {c, -s, 0, s, c, 0, 0, 0, 1};
    std::copy(M, M + 9, J);
    return true;
  }
  bool Minus(const double* y, const double* x, double* d) const override {
    const double c = std::cos(x[2]), s = std::sin(x[2]);
    const double dx = y[0] - x[0], dy = y[1] - x[1];
    const double th = WrapAngle(y[2] - x[2]);
    Se2VInv(th, c * dx + s * dy, -s * dx + c * dy, d);
    d[2] = th;
    return true;
  }
  bool MinusJacobian(const double* x, double* J) const override {
    const double c = std::cos(x[2]), s = std::sin(x[2]);
    const double M[9] = {c, s, 0, -s, c, 0, 0, 0, 1};
    std::copy(M, M + 9, J);
    return true;
  }
};

// SE(3), ambient [t; qx, qy, qz, qw], tangent [rho; omega]:
// Plus = (t + R(q) V(omega) rho, q (x) Exp(omega)), the quaternion re-normalized.
class Se3Manifold final : public ceres::Manifold {
 public:
  int AmbientSize() const override { return 7; }
  int TangentSize() const override { return 6; }
  bool Plus(const double* x, const double* d, double* y) const override {
    const Eigen::Map<const Eigen::Vector3d> t(x), rho(d), w(d + 3);
    const Eigen::Map<const Eigen::Quaterniond> q(x + 3);
    const double th2 = w.squaredNorm();
    double b, c, sh, ch;  // V = I + b W + c W^2; Exp_q = [sh w, ch]
    if (th2 < 1e-10) {
      b = 0.5 - th2 / 24.0;
      c = 1.0 / 6.0 - th2 / 120.0;
      sh = 0.5 - th2 / 48.0;
      ch = 1.0 - th2 / 8.0;
    } else {
      const double th = std::sqrt(th2);
      const double s2 = std::sin(0.5 * th);
      b = 2.0 * s2 * s2 / th2;  // (1 - cos th) / th^2 without cancellation
      c = (th - std::sin(th)) / (th2 * th);
      sh = std::sin(0.5 * th) / th;
      ch = std::cos(0.5 * th);
    }
    const Eigen::Vector3d wr = w.cross(rho);
    const Eigen::Vector3d v = rho + b * wr + c * w.cross(wr);
    Eigen::Map<Eigen::Vector3d> ty(y);
    Eigen::Map<Eigen::Quaterniond> qy(y + 3);
    ty = t + q * v;
    const Eigen::Quaterniond dq(ch, sh * w[0], sh * w[1], sh * w[2]);
    qy = (q * dq).normalized();
    return true;
  }
  bool PlusJacobian(const double* x, double* J) const override {
    Eigen::Map<Eigen::Matrix<double, 7, 6, Eigen::RowMajor>> M(J);
    const Eigen::Map<const Eigen::Quaterniond> q(x + 3);
    M.setZero();
    M.topLeftCorner<3, 3>() = q.toRotationMatrix();
    M.bottomRightCorner<4, 3>() = 0.5 * QuatRightJacobian(q);
    return true;
  }
  bool Minus(const double* y, const double* x, double* d) const override {
    const Eigen::Map<const Eigen::Vector3d> tx(x), ty(y);
    const Eigen::Map<const Eigen::Quaterniond> qx(x + 3), qy(y + 3);
    Eigen::Quaterniond dq = qx.conjugate() * qy;
    if (dq.w() < 0.0) dq.coeffs() = -dq.coeffs();
    const Eigen::Vector3d t = qx.conjugate() * (ty - tx);
    const Eigen::Vector3d w = QuatLog(dq);
    const Eigen::Vector3d rho = So3VInv(w, t);
    for (int k = 0; k < 3; ++k) d[k] = rho[k], d[3 + k] = w[k];
    return true;
  }
  bool MinusJacobian(const double* x, double* J) const override {
    Eigen::Map<Eigen::Matrix<double, 6, 7, Eigen::RowMajor>> M(J);
    const Eigen::Map<const Eigen::Quaterniond> q(x + 3);
    M.setZero();
    M.topLeftCorner<3, 3>() = q.toRotationMatrix().transpose();
    M.bottomRightCorner<3, 4>() = 2.0 * QuatRightJacobian(q).transpose();
    return true;
  }

 private:
  // d(q (x) [v, 1]) / dv in (x, y, z, w) order; orthonormal columns for a unit q.
  static Eigen::Matrix<double, 4, 3> QuatRightJacobian(const Eigen::Quaterniond& q) {
    Eigen::Matrix<double, 4, 3> Q;
    Q << q.w(), -q.z(), q.y(),
         q.z(), q.w(), -q.x(),
        -q.y(), q.x(), q.w(),
        -q.x(), -q.y(), -q.z();
    return Q;
  }
};

}  // namespace rbench
