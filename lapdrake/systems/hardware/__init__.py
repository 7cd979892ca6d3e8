"""Systems only the hardware diagram has: the wire to the FR3 drivers, the BLE loggers, the
endoscope grabber and the operator's console.
"""
