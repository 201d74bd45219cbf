"""The ROS contract: topics with their types and QoS (:mod:`.topics`), node parameters and the
node life cycle (:mod:`.params`), message conversions (:mod:`.conv`), command message types
(:mod:`.commands`). The only part of the foundation that imports ROS modules."""
