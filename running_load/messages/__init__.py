"""The messages: topics and types, their fields, their CDR bytes, and the Imu admission checks."""
