include(GNUInstallDirs)
# The browser viewer parasightd serves on http: listeners (TypeScript, three.js, protobufjs; bundled
# by esbuild). Built when Node.js is present and its npm packages are installed (`scripts/dev web`
# runs `npm ci` from the committed package-lock.json); otherwise parasightd serves only the WebSocket.
find_program(PARASIGHT_NODE node)
set(PARASIGHT_VIEWER_DIR ${CMAKE_CURRENT_BINARY_DIR}/dist)
if(PARASIGHT_NODE AND EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/node_modules/esbuild/package.json)
  file(GLOB _viewer_sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.ts)
  add_custom_command(
    OUTPUT ${PARASIGHT_VIEWER_DIR}/index.html ${PARASIGHT_VIEWER_DIR}/viewer.js ${PARASIGHT_VIEWER_DIR}/parasight.proto
    COMMAND ${PARASIGHT_NODE} ${CMAKE_CURRENT_SOURCE_DIR}/build.mjs --out ${PARASIGHT_VIEWER_DIR}
    DEPENDS ${_viewer_sources} index.html style.css build.mjs package-lock.json ${PROJECT_SOURCE_DIR}/proto/parasight.proto
    WORKING_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR}
    COMMENT "Building the browser viewer"
    VERBATIM)
  add_custom_target(parasight_viewer ALL DEPENDS ${PARASIGHT_VIEWER_DIR}/index.html)
  install(DIRECTORY ${PARASIGHT_VIEWER_DIR}/ DESTINATION ${CMAKE_INSTALL_DATADIR}/parasight/web)
  if(PARASIGHT_TESTS)
    # Debian's chromium, headless, against a real parasightd (skips with 77 without chromium).
    add_test(NAME web/browser
             COMMAND ${PARASIGHT_NODE} ${CMAKE_CURRENT_SOURCE_DIR}/tests/browser_test.mjs
                     --daemon $<TARGET_FILE:parasightd> --web-root ${PARASIGHT_VIEWER_DIR}
                     --artefacts ${PROJECT_BINARY_DIR}/test-artefacts/viewer)
    # Alone: chromium and a live daemon take both cores, and timed suites beside it would time out.
    set_tests_properties(web/browser PROPERTIES SKIP_RETURN_CODE 77 RUN_SERIAL TRUE)
    parasight_test_properties(web/browser e2e 240)
  endif()
else()
  message(STATUS "viewer: not built (needs Node.js and its npm packages: scripts/dev web)")
endif()
