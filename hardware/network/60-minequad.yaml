# netplan for the robot's Xavier (copy to /etc/netplan/, `netplan apply`). The Xavier's Ethernet port
# goes to a small onboard switch with the Ouster, the Vision 60 mainboard and the Rajant radio.
# Check the interface name with `ip link` (eth0 on the AGX Xavier devkit carrier).
network:
  version: 2
  renderer: networkd
  ethernets:
    eth0:
      dhcp4: false
      link-local: []
      addresses:
        - 192.168.50.1/24     # sensor subnet: the Ouster is 192.168.50.2 (ouster.host); udp_dest = this
        # - 10.0.0.11/16      # the Rajant mesh subnet of this robot (your mesh plan; one per robot)
