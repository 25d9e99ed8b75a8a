<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS 2.14 profile for fednpg-ros: multi-megabyte Float64MultiArray messages
  (d = 727,074 x 2 rows = 11.6 MB) from several agents at once. Loaded through
  FASTRTPS_DEFAULT_PROFILES_FILE, which msgs_adapter.dds_env sets.

  * Shared memory: the default segment is 512 KB, far below one message. A segment
    belongs to the *sending* participant (one per process) and is committed in /dev/shm
    in full when the participant starts, so its size is a per-process memory cost:
    64 MB holds five 11.6 MB messages in flight, and a sender that needs more waits
    for readers to release buffers (reliable delivery) rather than losing data.
    Measured here, 8 publisher processes x 20 messages of 11.6 MB to one subscriber:
    160/160 in ~3-5 s with this profile, 160/160 in 16-29 s without it, 50/160 with
    KEEP_LAST(10).
  * Fast DDS cuts samples to the smallest maxMessageSize of the participant's
    transports (UDP: 64 KB), so one message is ~180 SHM buffers; port_queue_capacity
    (default 512) is raised so that many concurrent senders to one reader do not
    overflow its port (measured: 3x slower with the default).
  * UDPv4 stays so that nodes on other hosts (or network namespaces) still talk.
  * useBuiltinTransports=false, or Fast DDS adds its own 512 KB SHM transport. Note
    that ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST makes rmw_fastrtps append a default
    SHM + UDPv4 pair anyway; delivery is still complete, somewhat slower.
  * Writer/reader profiles: rmw_fastrtps applies each publisher's and subscription's
    ROS QoS (msgs_adapter.qos) on top of these, so reliability and history here only
    matter for entities created with SYSTEM_DEFAULT QoS. publishMode and the history
    memory policies are read from XML only with RMW_FASTRTPS_USE_QOS_FROM_XML=1; they
    repeat the rmw_fastrtps (Jazzy) defaults, SYNCHRONOUS and PREALLOCATED_WITH_REALLOC,
    so that setting that variable changes nothing.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
    <profiles>
        <transport_descriptors>
            <transport_descriptor>
                <transport_id>fednpg_shm</transport_id>
                <type>SHM</type>
                <segment_size>67108864</segment_size>
                <port_queue_capacity>4096</port_queue_capacity>
            </transport_descriptor>
            <transport_descriptor>
                <transport_id>fednpg_udp</transport_id>
                <type>UDPv4</type>
            </transport_descriptor>
        </transport_descriptors>

        <participant profile_name="fednpg_large_participant" is_default_profile="true">
            <rtps>
                <builtin>
                    <readerHistoryMemoryPolicy>PREALLOCATED_WITH_REALLOC</readerHistoryMemoryPolicy>
                    <writerHistoryMemoryPolicy>PREALLOCATED_WITH_REALLOC</writerHistoryMemoryPolicy>
                </builtin>
                <userTransports>
                    <transport_id>fednpg_shm</transport_id>
                    <transport_id>fednpg_udp</transport_id>
                </userTransports>
                <useBuiltinTransports>false</useBuiltinTransports>
            </rtps>
        </participant>

        <data_writer profile_name="fednpg_large_writer" is_default_profile="true">
            <topic>
                <historyQos>
                    <kind>KEEP_ALL</kind>
                </historyQos>
            </topic>
            <qos>
                <reliability>
                    <kind>RELIABLE</kind>
                </reliability>
                <publishMode>
                    <kind>SYNCHRONOUS</kind>
                </publishMode>
            </qos>
            <historyMemoryPolicy>PREALLOCATED_WITH_REALLOC</historyMemoryPolicy>
        </data_writer>

        <data_reader profile_name="fednpg_large_reader" is_default_profile="true">
            <topic>
                <historyQos>
                    <kind>KEEP_ALL</kind>
                </historyQos>
            </topic>
            <qos>
                <reliability>
                    <kind>RELIABLE</kind>
                </reliability>
            </qos>
            <historyMemoryPolicy>PREALLOCATED_WITH_REALLOC</historyMemoryPolicy>
        </data_reader>
    </profiles>
</dds>
