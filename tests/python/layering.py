"""DESIGN.md's table of layers, written out independently of the build's own check, and the
rules a build must satisfy: each layer links only the layers below it, plus the third-party
libraries it is allowed; algorithm sources include no device or socket headers."""
import json
import pathlib
import re

LAYERS = ["common", "capture", "tracking", "reconstruction", "proto", "server", "pipeline", "programs"]

# Our layers each layer may link: only layers below it, and of those only what its "must not
# know about" column leaves (tracking never sees capture; reconstruction never sees images).
LAYER_DEPS = {
    "common": set(),
    "capture": {"common"},
    "tracking": {"common"},
    "reconstruction": {"common"},
    "proto": {"common"},
    "server": {"common", "proto"},
    "pipeline": {"common", "capture", "tracking", "reconstruction", "proto", "server"},
    "programs": set(LAYERS),
}

# Third-party link items allowed per layer (None = anything).
ALLOWED = {
    "common": {"Eigen3::Eigen"},
    "capture": {"opencv_core", "opencv_imgproc", "opencv_imgcodecs", "opencv_videoio", "Threads::Threads",
                "PkgConfig::libcamera", "PkgConfig::libusb", "PkgConfig::libjpeg",
                # MCAP recordings: frames as protobuf messages of capture's own schema (not the protocol's)
                "protobuf::libprotobuf",
                # the synthetic camera's marker scene draws its ArUco marker
                "opencv_aruco"},
    "tracking": {"opencv_core", "opencv_imgproc", "opencv_features2d", "opencv_calib3d", "opencv_aruco", "Threads::Threads"},
    "reconstruction": {"Ceres::ceres", "Threads::Threads"},
    "proto": {"protobuf::libprotobuf"},
    "server": {"Threads::Threads", "PkgConfig::libsystemd", "PkgConfig::libwebsockets"},
    "pipeline": {"Threads::Threads"},
    "programs": None,
}

# Headers a layer's sources must never include (DESIGN.md: algorithms never include device or
# socket headers; only reconstruction uses Ceres).
DEVICE_OR_SOCKET = r"linux/videodev2\.h|libv4l2\.h|libcamera/|libusb|sys/socket\.h|sys/epoll\.h|netinet/|sys/un\.h"
FORBIDDEN_INCLUDES = {
    "common": DEVICE_OR_SOCKET + r"|opencv2/|ceres/|google/protobuf",
    "capture": r"sys/socket\.h|sys/epoll\.h|ceres/|parasight/(tracking|reconstruction|server|pipeline)/",
    "tracking": DEVICE_OR_SOCKET + r"|ceres/|opencv2/videoio|opencv2/highgui|parasight/capture/",
    "reconstruction": DEVICE_OR_SOCKET + r"|opencv2/|parasight/(capture|tracking)/",
    "proto": DEVICE_OR_SOCKET + r"|opencv2/|ceres/",
    "server": r"linux/videodev2\.h|libcamera/|opencv2/|ceres/|parasight/(capture|tracking|reconstruction)/",
}


def load_graph(path: pathlib.Path) -> dict:
    graph = json.loads(path.read_text())
    for target in graph.values():
        target["links"] = [item for item in target["links"].split(";") if item]
    return graph


def link_closure(graph: dict, target: str) -> set:
    """Everything `target` links, directly or through our own libraries."""
    seen, stack = set(), list(graph[target]["links"])
    while stack:
        item = stack.pop()
        # Generator expressions such as $<LINK_ONLY:x> wrap plain names.
        match = re.fullmatch(r"\$<LINK_ONLY:(.*)>", item)
        item = match.group(1) if match else item
        if item in seen:
            continue
        seen.add(item)
        if item in graph:
            stack.extend(graph[item]["links"])
    return seen


def violations(graph: dict) -> list:
    problems = []
    for name, target in graph.items():
        layer = target["layer"]
        allowed = ALLOWED[layer]
        for item in link_closure(graph, name):
            if item in graph:
                if graph[item]["layer"] not in LAYER_DEPS[layer] | {layer}:
                    problems.append(f"{name} ({layer}) links {item} ({graph[item]['layer']})")
            elif allowed is not None and item not in allowed and not _is_allowed_transitively(graph, name, item):
                problems.append(f"{name} ({layer}) links third-party {item}")
    return problems


def _is_allowed_transitively(graph: dict, name: str, item: str) -> bool:
    # A third-party item that arrives only through one of our lower layers is that layer's
    # business (e.g. capture's OpenCV reaching a program); it is checked at that layer.
    return any(item in link_closure(graph, dep) for dep in graph[name]["links"] if dep in graph)


def include_violations(root: pathlib.Path, graph: dict) -> list:
    problems = []
    include = re.compile(r'^\s*#\s*include\s*[<"]([^>"]+)[>"]', re.M)
    for name, target in graph.items():
        pattern = FORBIDDEN_INCLUDES.get(target["layer"])
        if not pattern:
            continue
        source_dir = pathlib.Path(target["source_dir"])
        for path in sorted(source_dir.rglob("*")):
            if path.suffix not in {".h", ".hpp", ".cpp", ".cc"}:
                continue
            for header in include.findall(path.read_text(errors="replace")):
                if re.search(pattern, header):
                    problems.append(f"{path.relative_to(root)} ({target['layer']}) includes <{header}>")
    return problems
