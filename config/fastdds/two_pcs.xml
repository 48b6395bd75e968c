<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for one PC of the two-PC set-up (doc/two_pcs.md): the rig PC (drivers and
  the loop) and the analysis PC (recorder, sweep analysis, live view).

  A template: replace SELF_ADDRESS with this PC's address on the rig network and PEER_ADDRESS
  with the other PC's, e.g. on the rig PC

      sed -e s/SELF_ADDRESS/192.168.50.1/ -e s/PEER_ADDRESS/192.168.50.2/ \
          config/fastdds/two_pcs.xml > ~/.ros/fastdds_rig_pc.xml
      export FASTDDS_DEFAULT_PROFILES_FILE=~/.ros/fastdds_rig_pc.xml
      export ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT   # rmw leaves this profile alone

  and the same with the two addresses swapped on the analysis PC.
  (his_control.orchestration.hosts.fastdds_profile does the same for test/e2e/test_two_hosts.py.)

  What it sets:
  - UDPv4 only, on SELF_ADDRESS only (interfaceWhiteList): no shared-memory transport, no other
    interface (a lab LAN, Wi-Fi, docker bridges) carries or receives the graph's traffic;
  - no multicast: discovery is unicast to the initial peers, this PC itself (its other
    processes) and the other PC, on the ports of participant ids 0..31 of the domain
    (7410 + 250 * ROS_DOMAIN_ID + 2 * id; user data 7411 + ...). Up to 32 ROS processes per PC.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>rig_network_udp</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>SELF_ADDRESS</address>
      </interfaceWhiteList>
      <!-- initial peers without a port: try this many participant ids on each peer -->
      <maxInitialPeersRange>32</maxInitialPeersRange>
    </transport_descriptor>
  </transport_descriptors>

  <participant profile_name="two_pcs" is_default_profile="true">
    <rtps>
      <useBuiltinTransports>false</useBuiltinTransports>
      <userTransports>
        <transport_id>rig_network_udp</transport_id>
      </userTransports>
      <builtin>
        <!-- a unicast discovery locator only: Fast DDS then adds no multicast one -->
        <metatrafficUnicastLocatorList>
          <locator>
            <udpv4>
              <address>SELF_ADDRESS</address>
            </udpv4>
          </locator>
        </metatrafficUnicastLocatorList>
        <initialPeersList>
          <locator>
            <udpv4>
              <address>SELF_ADDRESS</address>
            </udpv4>
          </locator>
          <locator>
            <udpv4>
              <address>PEER_ADDRESS</address>
            </udpv4>
          </locator>
        </initialPeersList>
      </builtin>
    </rtps>
  </participant>
</profiles>
