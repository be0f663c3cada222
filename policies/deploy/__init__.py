"""Serial deployment to the STM32 lower controller: the wire protocol, the host link and adapter
(host/), the controller's emulator (emulator/) and the camera report both of them read."""
