# The hardware diagram against the simulated rig: `lapdrake sim-driver` in a second process (docs/design.md §8,
# lapdrake/sim_driver.py). Only the station differs from hardware.yaml; both sides read this file:
#   unshare -n sh -c 'ip link set lo up && ip route add 224.0.0.0/4 dev lo &&
#     (lapdrake sim-driver --hardware-scenario diagrams/hardware_sim_driver.yaml --seed 0 --summary rig.json > rig.log &
#      until grep -q serving rig.log; do sleep 0.5; done; lapdrake hardware --scenario diagrams/hardware_sim_driver.yaml --driver scripted --seed 0 \
#        --auto-operator --summary hw.json; kill %1; wait)'
# UDP multicast with ttl 0 (never off this host; run it only inside a private network namespace, as
# above), the sim-driver's published clock followed (every bound below is in simulated seconds), its
# loggers over the bus, its endoscope as the loopback MJPEG stream named by capture_device (the
# sim-driver serves on that port). Never real robots: clock sim_driver refuses real_hardware.
scenario:
  duration_s: 10.0
  station: !HardwareStation
    lcm_url: "udpm://239.255.76.67:7667?ttl=0"
    lcm_open: false
    clock: sim_driver           # follow the sim-driver's LAPDRAKE_SIM_CLOCK (FollowedClock)
    clock_lost_after_s: 2.0     # host seconds without its clock: the sim-driver is gone
    rig_lost_after_s: 1.0       # then the run ends, held and disarmed, exit 3
    logger_transport: sim_driver
    capture_device: "http://127.0.0.1:8763/endoscope.mjpg"  # the sim-driver's MJPEG stream (its port)
    operator_input: terminal    # --auto-operator arms and holds the dead-man for a scripted run
    real_hardware: false
  control:
    driver: none                # --driver scripted: the scripted surgeon; --policy: a checkpoint
    phase_source: manual
    policy_synchronous: false
