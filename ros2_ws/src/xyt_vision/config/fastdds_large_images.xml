<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for 1024 x 768 camera images (786 kB) between processes on one machine.

  With Fast DDS's built-in transports a best-effort (sensor-data QoS) image of that size
  does not fit the default 512 kB shared-memory segment: about two frames in three were
  lost, even at 7.5 frames/s (measured with Fast DDS 2.14 from the Jazzy wheels). With
  this profile 30 of 30 frames arrived at 75 frames/s. Every process of the graph must
  use it (publishers and subscribers):
      export FASTRTPS_DEFAULT_PROFILES_FILE=<this file>     (Fast DDS 2.x reads this name)
  UDP stays on the loopback interface (discovery on localhost only). The alternative
  without a profile: reliable QoS end to end (vision_node -p reliable:=true; sim_camera
  and image_publisher publish reliably), which also delivered every frame.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>xyt_shm_32mb</transport_id>
      <type>SHM</type>
      <segment_size>33554432</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>xyt_udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="xyt_large_images" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>xyt_shm_32mb</transport_id>
        <transport_id>xyt_udp_loopback</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
