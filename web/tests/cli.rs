//! The `ncs-web` binary: `user add` and `user list`, and `serve` answering on a port.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::process::{Command, Stdio};
use std::time::Duration;

use ncs_web::store::Store;

fn ncs_web() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ncs-web"))
}

#[test]
fn user_add_stores_an_argon2id_hash_of_the_password_file_and_needs_one() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("web.sqlite");
    let password = dir.path().join("pw");
    std::fs::write(&password, "correct horse battery\n").unwrap();
    let out = ncs_web()
        .args(["user", "add", "ann", "--level", "2", "--password-file"])
        .arg(&password)
        .arg("--db")
        .arg(&db)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let store = Store::open(&db).unwrap();
    // The trailing newline is not part of the password.
    assert!(
        store
            .verify_user("ann", "correct horse battery")
            .unwrap()
            .is_some()
    );
    assert!(
        store
            .verify_user("ann", "correct horse battery\n")
            .unwrap()
            .is_none()
    );
    drop(store);

    // No password file: refused by the argument parser, nothing created.
    let out = ncs_web()
        .args(["user", "add", "bob", "--level", "1", "--db"])
        .arg(&db)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--password-file"));
    // A bad level, a duplicate and a short password are refused with the reason.
    let cases: [(&str, &str, &str); 3] = [
        ("bob", "3", "level"),
        ("ann", "1", "exists"),
        ("cat", "1", "at least 8"),
    ];
    std::fs::write(dir.path().join("short"), "short").unwrap();
    for (name, level, reason) in cases {
        let file = if reason == "at least 8" {
            dir.path().join("short")
        } else {
            password.clone()
        };
        let out = ncs_web()
            .args(["user", "add", name, "--level", level, "--password-file"])
            .arg(&file)
            .arg("--db")
            .arg(&db)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{name}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(reason), "{name}: {stderr}");
    }
    let out = ncs_web()
        .args(["user", "list", "--db"])
        .arg(&db)
        .output()
        .unwrap();
    assert_eq!(String::from_utf8_lossy(&out.stdout), "ann\t2\n");
}

#[test]
fn serve_prints_its_url_and_answers_with_json() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("web.sqlite");
    let mut child = ncs_web()
        .args(["serve", "--listen", "127.0.0.1:0", "--db"])
        .arg(&db)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let addr = line
        .trim()
        .strip_prefix("http://")
        .unwrap()
        .trim_end_matches('/')
        .to_string();
    let mut stream = TcpStream::connect(&addr).unwrap();
    stream
        .set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    write!(
        stream,
        "GET /api/status HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut response = String::new();
    stream.read_to_string(&mut response).unwrap();
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(response.starts_with("HTTP/1.1 401"), "{response}");
    assert!(
        response.contains("\"message\":\"not logged in\""),
        "{response}"
    );
}

#[test]
fn without_db_the_store_is_web_sqlite_in_the_run_root() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("runs");
    let password = dir.path().join("pw");
    std::fs::write(&password, "correct horse battery\n").unwrap();
    let run = |args: &[&str], extra: &[&std::path::Path]| {
        ncs_web()
            .args(args)
            .args(extra)
            .env("NCS_RUN_ROOT", &root)
            .env_remove("NCS_WEB_DB")
            .output()
            .unwrap()
    };
    // No store yet: listing says where it looked and how to make one; nothing is created.
    let out = run(&["user", "list"], &[]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    let default = root.join("web.sqlite");
    assert!(stderr.contains(&default.display().to_string()), "{stderr}");
    assert!(stderr.contains("ncs-web user add"), "{stderr}");
    assert!(!root.exists());
    // `user add` makes the run root and the store in it.
    let out = run(
        &["user", "add", "ann", "--level", "2", "--password-file"],
        &[&password],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(default.is_file());
    let out = run(&["user", "list"], &[]);
    assert_eq!(String::from_utf8_lossy(&out.stdout), "ann\t2\n");
    // --db overrides it.
    let other = dir.path().join("other.sqlite");
    let out = run(&["user", "list", "--db"], &[&other]);
    assert!(out.status.success());
    assert_eq!(String::from_utf8_lossy(&out.stdout), "");
    // `serve` opens the same store: ann logs in.
    let mut child = ncs_web()
        .args(["serve", "--listen", "127.0.0.1:0"])
        .env("NCS_RUN_ROOT", &root)
        .env_remove("NCS_WEB_DB")
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let addr = line
        .trim()
        .strip_prefix("http://")
        .unwrap()
        .trim_end_matches('/')
        .to_string();
    let body = r#"{"user":"ann","password":"correct horse battery"}"#;
    let mut stream = TcpStream::connect(&addr).unwrap();
    stream
        .set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    write!(
        stream,
        "POST /api/login HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/json\r\n\
         Content-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    )
    .unwrap();
    let mut response = String::new();
    let read = stream.read_to_string(&mut response);
    child.kill().unwrap();
    child.wait().unwrap();
    read.unwrap();
    assert!(response.starts_with("HTTP/1.1 200"), "{response}");
}
