#include "parasight/proto/validate.h"

#include <string>

namespace parasight::proto {

Status ValidateFromClient(const v1::Envelope& message) {
  switch (message.message_case()) {
    case v1::Envelope::kHello: {
      const v1::Hello& hello = message.hello();
      if (!hello.has_version()) return InvalidArgument("hello.version is missing");
      if (hello.client_name().size() > 256) return InvalidArgument("hello.client_name is longer than 256 bytes");
      if (hello.token().size() > 1024) return InvalidArgument("hello.token is longer than 1024 bytes");
      return Status::Ok();
    }
    case v1::Envelope::kSubscribe: {
      const v1::Subscribe& subscribe = message.subscribe();
      if (subscribe.streams_size() > 16) return InvalidArgument("subscribe.streams lists more than 16 streams");
      for (int stream : subscribe.streams()) {
        if (!v1::Stream_IsValid(stream) || stream == v1::STREAM_UNSPECIFIED) {
          return InvalidArgument("subscribe.streams holds unknown stream " + std::to_string(stream));
        }
      }
      if (subscribe.decimation() > 10000) return InvalidArgument("subscribe.decimation above 10000");
      return Status::Ok();
    }
    case v1::Envelope::kControlRequest: {
      const v1::ControlRequest& request = message.control_request();
      switch (request.request_case()) {
        case v1::ControlRequest::kExport:
          if (!v1::ExportFormat_IsValid(request.export_().format()) ||
              request.export_().format() == v1::EXPORT_UNSPECIFIED) {
            return InvalidArgument("control_request.export.format is not a known format");
          }
          return Status::Ok();
        case v1::ControlRequest::kStartSession:
          if (request.start_session().source_uri().size() > 4096) {
            return InvalidArgument("control_request.start_session.source_uri is longer than 4096 bytes");
          }
          return Status::Ok();
        case v1::ControlRequest::kSolveView: {
          const v1::ControlRequest::SolveView& v = request.solve_view();
          if (v.goals_size() < 1 || v.goals_size() > 64) return InvalidArgument("control_request.solve_view needs 1 to 64 goals");
          if (v.max_iterations() > 100) return InvalidArgument("control_request.solve_view.max_iterations is above 100");
          return Status::Ok();
        }
        case v1::ControlRequest::kBuildCameraPath: {
          const v1::CameraPath& path = request.build_camera_path().path();
          if (path.keyframes_size() < 2 || path.keyframes_size() > 256) {
            return InvalidArgument("control_request.build_camera_path needs 2 to 256 keyframes");
          }
          if (path.control_points_size() > 64) return InvalidArgument("control_request.build_camera_path: at most 64 control points");
          const std::uint32_t span = path.keyframes(path.keyframes_size() - 1).frame() - path.keyframes(0).frame();
          if (path.keyframes(path.keyframes_size() - 1).frame() < path.keyframes(0).frame() || span > 100000) {
            return InvalidArgument("control_request.build_camera_path: keyframes must span 1 to 100000 frames");
          }
          return Status::Ok();
        }
        case v1::ControlRequest::kListSources:
        case v1::ControlRequest::kStopSession:
        case v1::ControlRequest::kReset:
        case v1::ControlRequest::kGetMapSnapshot:
          return Status::Ok();
        case v1::ControlRequest::REQUEST_NOT_SET:
          break;
      }
      return InvalidArgument("control_request carries no request");
    }
    case v1::Envelope::MESSAGE_NOT_SET:
      return InvalidArgument("empty envelope");
    default:
      return InvalidArgument("a client may send hello, subscribe or control_request, not this message");
  }
}

}  // namespace parasight::proto
