// Cairn's Ceres reference for BAL problems: the usual Snavely reprojection cost (angle-axis rotation,
// translation, f, k1, k2; P = R X + t, p = -P.xy / P.z, pixel = f (1 + k1 |p|^2 + k2 |p|^4) p) with
// automatic differentiation, solved by Levenberg-Marquardt with the Schur linear solvers.
//
// Usage: ceres_bal FILE [--solver dense|sparse|iterative] [--threads N] [--max-iterations N]
// Prints Ceres's full report and a last line "ceres: initial X final Y iterations N seconds S".
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

#include <ceres/ceres.h>
#include <ceres/rotation.h>

namespace {

struct BalProblem {
  int num_cameras = 0, num_points = 0, num_observations = 0;
  std::vector<int> camera_index, point_index;
  std::vector<double> observations;  // x, y per observation
  std::vector<double> parameters;    // 9 per camera, then 3 per point

  bool Load(const char* path) {
    FILE* f = std::fopen(path, "r");
    if (!f) return false;
    if (std::fscanf(f, "%d %d %d", &num_cameras, &num_points, &num_observations) != 3) return false;
    camera_index.resize(num_observations);
    point_index.resize(num_observations);
    observations.resize(2 * num_observations);
    for (int i = 0; i < num_observations; ++i) {
      if (std::fscanf(f, "%d %d %lf %lf", &camera_index[i], &point_index[i], &observations[2 * i],
                      &observations[2 * i + 1]) != 4)
        return false;
    }
    parameters.resize(9 * num_cameras + 3 * num_points);
    for (double& p : parameters) {
      if (std::fscanf(f, "%lf", &p) != 1) return false;
    }
    std::fclose(f);
    return true;
  }
  double* camera(int i) { return &parameters[9 * i]; }
  double* point(int i) { return &parameters[9 * num_cameras + 3 * i]; }
};

// The reprojection error of one observation, as BAL defines the camera.
struct SnavelyReprojectionError {
  SnavelyReprojectionError(double x, double y) : observed_x(x), observed_y(y) {}

  template <typename T>
  bool operator()(const T* const camera, const T* const point, T* residuals) const {
    T p[3];
    ceres::AngleAxisRotatePoint(camera, point, p);
    p[0] += camera[3];
    p[1] += camera[4];
    p[2] += camera[5];
    const T xp = -p[0] / p[2];
    const T yp = -p[1] / p[2];
    const T r2 = xp * xp + yp * yp;
    const T distortion = 1.0 + r2 * (camera[7] + camera[8] * r2);
    residuals[0] = camera[6] * distortion * xp - observed_x;
    residuals[1] = camera[6] * distortion * yp - observed_y;
    return true;
  }

  double observed_x, observed_y;
};

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: %s FILE [--solver dense|sparse|iterative] [--threads N]\n", argv[0]);
    return 2;
  }
  std::string solver = "sparse";
  int threads = 1, max_iterations = 100;
  for (int i = 2; i + 1 < argc; i += 2) {
    if (!std::strcmp(argv[i], "--solver")) solver = argv[i + 1];
    else if (!std::strcmp(argv[i], "--threads")) threads = std::atoi(argv[i + 1]);
    else if (!std::strcmp(argv[i], "--max-iterations")) max_iterations = std::atoi(argv[i + 1]);
  }
  BalProblem bal;
  if (!bal.Load(argv[1])) {
    std::fprintf(stderr, "cannot read %s\n", argv[1]);
    return 1;
  }
  ceres::Problem problem;
  for (int i = 0; i < bal.num_observations; ++i) {
    auto* cost = new ceres::AutoDiffCostFunction<SnavelyReprojectionError, 2, 9, 3>(
        new SnavelyReprojectionError(bal.observations[2 * i], bal.observations[2 * i + 1]));
    problem.AddResidualBlock(cost, nullptr, bal.camera(bal.camera_index[i]), bal.point(bal.point_index[i]));
  }
  ceres::Solver::Options options;
  options.minimizer_progress_to_stdout = true;
  options.max_num_iterations = max_iterations;
  options.num_threads = threads;
  if (solver == "dense") options.linear_solver_type = ceres::DENSE_SCHUR;
  else if (solver == "iterative") {
    options.linear_solver_type = ceres::ITERATIVE_SCHUR;
    options.preconditioner_type = ceres::SCHUR_JACOBI;
  } else options.linear_solver_type = ceres::SPARSE_SCHUR;
  ceres::Solver::Summary summary;
  ceres::Solve(options, &problem, &summary);
  std::printf("%s\n", summary.FullReport().c_str());
  std::printf("ceres: initial %.6e final %.6e iterations %d seconds %.3f\n", summary.initial_cost,
              summary.final_cost, static_cast<int>(summary.iterations.size()) - 1,
              summary.total_time_in_seconds);
  return summary.IsSolutionUsable() ? 0 : 1;
}
