<?xml version="1.0" encoding="UTF-8"?>
<!--
  SROS2 access-control policy of the bilinear_aod graph: one enclave per node, and the
  topics each may publish and subscribe (from bilinear_aod.interfaces.TOPICS; a test checks
  that they agree). Make the permissions with
    ros2 security create_permission <keystore> /aod/<node> aod.policy.xml
  or every enclave at once with
    ros2 security generate_artifacts -k <keystore> -p aod.policy.xml
  (see docs/security.md). Under another namespace, change ns="/aod" and the enclave paths.
-->
<policy version="0.2.0">
  <enclaves>
    <enclave path="/aod/viewpoint_server">
      <profiles>
        <profile ns="/aod" node="viewpoint_server">
          <topics publish="ALLOW">
            <topic>image</topic>
            <topic>viewpoint</topic>
            <topic>episode</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>view_request</topic>
            <topic>next_view</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/aod/detector_stub">
      <profiles>
        <profile ns="/aod" node="detector_stub">
          <topics publish="ALLOW">
            <topic>detection</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>image</topic>
            <topic>viewpoint</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/aod/policy">
      <profiles>
        <profile ns="/aod" node="policy">
          <topics publish="ALLOW">
            <topic>view_request</topic>
            <topic>next_view</topic>
            <topic>episode</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>image</topic>
            <topic>viewpoint</topic>
            <topic>detection</topic>
            <topic>episode</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/aod/episode_recorder">
      <profiles>
        <profile ns="/aod" node="episode_recorder">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>view_request</topic>
            <topic>next_view</topic>
            <topic>image</topic>
            <topic>viewpoint</topic>
            <topic>detection</topic>
            <topic>episode</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
  </enclaves>
</policy>
