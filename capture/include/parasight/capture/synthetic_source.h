#pragma once
// `synthetic:<scene>?...`: the synthetic camera as a FrameSource (the embedded default source).
//
// URI parameters (defaults in brackets):
//   frames=N [300]      number of frames; 0 = endless
//   seed=S [0]          scene, path, shake and noise seed
//   noise=SIGMA [0]     Gaussian pixel noise in grey levels
//   width=W [640] height=H [480] fps=F [30] fov=DEG [62]
//   lens=none|brown|fisheye|poelman3d [inferred]  the lens model (see common/intrinsics.h):
//     k1= k2= p1= p2= k3= (Brown-Conrady, as OpenCV) or k1..k4 with lens=fisheye (OpenCV's
//     equidistant fisheye), or kappa= (Poelman "3D"); normalized coordinates. Without lens=, k*/p*
//     mean brown and kappa poelman3d.
//   flicker=A [0]       relative brightness variation;  blur=E [0]  exposure / frame interval
//   shake=M [1]         handheld shake multiplier;       supersample=S [2]  anti-aliasing
//   roll=R [1]          share of the rotational shake about the optical axis (0..1)
//   rate=fast|realtime [fast]  fast: as fast as the consumer reads (lossless, like a replay);
//                              realtime: paced at fps and reported as a live source
//   colour=0|1 [0]      also fill Frame::colour (grey replicated: the synthetic sensor is mono)
//   What breaks real footage, each START:FRAMES (frames counted from 0):
//   blackout=S:N        N black frames from frame S (a covered lens)
//   whip=S:N[:DEG]      a swing of DEG [90] degrees sideways and back within N frames
//   hold=S:N            pure rotation: the centre stays put for N frames while the camera turns
//   exposure=S:N[:G]    the brightness gain ramps from 1 to G [0.5] over N frames and stays

#include <memory>
#include <string>

#include "parasight/capture/frame_source.h"
#include "parasight/capture/source_uri.h"
#include "parasight/capture/synthetic/synthetic_camera.h"

namespace parasight::capture {

struct SyntheticSourceOptions {
  synthetic::SyntheticCameraOptions camera;
  std::int64_t frames = 300;  // 0 = endless
  bool realtime = false;
  bool colour = false;

  static Expected<SyntheticSourceOptions> FromUri(const SourceUri& uri);

  // False, with the reason in *error, for settings that cannot run.
  bool IsValid(std::string* error = nullptr) const;
};

class SyntheticSource final : public FrameSource {
 public:
  explicit SyntheticSource(const SyntheticSourceOptions& options, std::string uri = "");

  Status Start() override;
  Expected<Frame> Next(std::chrono::milliseconds timeout) override;
  Status Stop() override;
  SourceInfo Info() const override;

  // The camera behind the source, for ground-truth queries (scene geometry, poses by index).
  const synthetic::SyntheticCamera& camera() const { return camera_; }

 private:
  SyntheticSourceOptions options_;
  std::string uri_;
  synthetic::SyntheticCamera camera_;
  bool started_ = false;
  std::int64_t next_index_ = 0;
  SteadyTime start_time_;
};

}  // namespace parasight::capture
