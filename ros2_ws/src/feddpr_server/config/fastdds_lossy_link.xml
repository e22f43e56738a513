<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS on a lossy link (feddpr's measurement, docs/server.md "Across hosts"):
     UDPv4 only, datagrams of at most 1,400 bytes. A model chunk then travels as RTPS
     fragments that fit one IP packet each, and reliability resends the lost fragments
     alone; with the default 64 KB datagrams (about 44 IP fragments each) one lost packet
     loses the whole datagram, and at 10 % loss no chunk got through in 300 s.
     Use: FASTDDS_DEFAULT_PROFILES_FILE=<this file> for every node, or
     the lossy-link option of scripts/feddpr train. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>udp_small_datagrams</transport_id>
      <type>UDPv4</type>
      <maxMessageSize>1400</maxMessageSize>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="feddpr_lossy_link" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>udp_small_datagrams</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
