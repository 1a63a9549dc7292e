"""Video path: H.264 encode/packetize, low-latency decode thread, video sources."""
