"""rosbag2 reading and writing with rosbags (ROS 2 Jazzy typestore), and nothing else.

* :mod:`bathy_fix.bag.reader`: :class:`~bathy_fix.bag.reader.BagReader` (MCAP or sqlite3,
  truncated bags recovered);
* :mod:`bathy_fix.bag.writer`: :class:`~bathy_fix.bag.writer.BagWriter`, a simulated
  mission written as a bag (:func:`~bathy_fix.bag.writer.write_simulation`);
* :mod:`bathy_fix.bag.metadata`: the custom_data keys bathy_fix writes, read back;
* :mod:`bathy_fix.bag.types`: the typestore, and rosbags messages from the outgoing message
  descriptions of :mod:`bathy_fix.interfaces.messages.outgoing`.

The replay application that runs the nodes' code over a bag is :mod:`bathy_fix.replay`.
"""
