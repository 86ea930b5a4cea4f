# systemd units, generated with this build's install paths.
include(GNUInstallDirs)
set(PARASIGHT_BIN_DIR ${CMAKE_INSTALL_FULL_BINDIR})
set(PARASIGHT_CONFIG_DIR ${CMAKE_INSTALL_FULL_SYSCONFDIR}/parasight)
set(PARASIGHT_DOC_DIR ${CMAKE_INSTALL_FULL_DOCDIR})
configure_file(parasightd@.service.in ${CMAKE_CURRENT_BINARY_DIR}/parasightd@.service @ONLY)
configure_file(parasightd@.socket.in ${CMAKE_CURRENT_BINARY_DIR}/parasightd@.socket @ONLY)
configure_file(parasightd-viewer@.socket.in ${CMAKE_CURRENT_BINARY_DIR}/parasightd-viewer@.socket @ONLY)
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/parasightd@.service ${CMAKE_CURRENT_BINARY_DIR}/parasightd@.socket
              ${CMAKE_CURRENT_BINARY_DIR}/parasightd-viewer@.socket
        DESTINATION lib/systemd/system)
install(FILES example.yaml DESTINATION ${CMAKE_INSTALL_SYSCONFDIR}/parasight)
install(FILES 70-parasight-camera.rules DESTINATION ${CMAKE_INSTALL_DOCDIR}/examples)
