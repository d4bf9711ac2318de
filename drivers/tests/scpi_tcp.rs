//! The SCPI driver over the raw SCPI socket (TCP port 5025 on a LAN instrument; here an
//! instrument emulated on loopback), including the instrument going away mid-run.

use std::io::{BufRead, BufReader, Write};
use std::net::TcpListener;
use std::thread;
use std::time::Duration;

use drivers::scpi::{FunctionGenerator, GeneratorConfig};
use drivers::{DriveOutput, Error, ErrorKind};

/// Serve one connection: answer `*IDN?`, `*OPC?`, `SYST:ERR?`; hang up after `hang_up_after`
/// `VOLT` commands.
fn serve(listener: TcpListener, hang_up_after: usize) -> thread::JoinHandle<Vec<String>> {
    thread::spawn(move || {
        let (stream, _) = listener.accept().unwrap();
        let mut writer = stream.try_clone().unwrap();
        let mut seen = Vec::new();
        let mut volts = 0;
        for line in BufReader::new(stream).lines() {
            let Ok(line) = line else { break };
            let reply = match line.as_str() {
                "*IDN?" => "Keysight Technologies,33500B,MY0001,4.00\n",
                "*OPC?" => "1\n",
                "SYST:ERR?" => "+0,\"No error\"\n",
                _ => "",
            };
            if line.starts_with("VOLT ") {
                volts += 1;
            }
            seen.push(line);
            if writer.write_all(reply.as_bytes()).is_err() || volts > hang_up_after {
                break;
            }
        }
        seen
    })
}

fn config() -> GeneratorConfig {
    GeneratorConfig {
        min_update_interval: Duration::ZERO,
        reply_timeout: Duration::from_millis(500),
        ..GeneratorConfig::default()
    }
}

#[test]
fn drives_a_lan_instrument_and_detects_the_connection_reset() {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    let server = serve(listener, 2);
    let mut generator = FunctionGenerator::open_tcp(addr, config()).unwrap();
    assert!(generator.identity().contains("33500B"));
    generator.set_amplitude(1.0).unwrap();
    generator.set_amplitude(1.2).unwrap();
    // The third VOLT makes the instrument hang up before it answers SYST:ERR?.
    let err = generator.set_amplitude(1.3).unwrap_err();
    assert!(
        matches!(err.kind(), ErrorKind::Disconnected | ErrorKind::Timeout),
        "{err}"
    );
    let seen = server.join().unwrap();
    assert!(seen.contains(&"VOLT 2.400000".to_owned()), "{seen:?}");
}

#[test]
fn nobody_listening_is_an_error_not_a_hang() {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    drop(listener);
    let err = FunctionGenerator::open_tcp(addr, config()).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Disconnected, "{err}");
}
